"""HSES protocol codec, client and emulator.

Byte layouts below are written out by hand from the HSES manual ("Options
Instructions for High-Speed Ethernet Server Function", FS100 edition
160766-1CD; the DX100 / DX200 / YRC1000 editions share it), as transcribed in
masayuki-kono/moto-hses docs/specs/hses-protocol.md (header, sub-headers,
added-status table) and hsinkoyu/fs100 fs100.py (data parts of 0x72, 0x75,
0x83, 0x8A, 0x8B). All fields little-endian.
"""
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from vs_drivers import hses
from vs_drivers.hses import HsesClient, HsesCommandError, HsesProtocolError, HsesTimeout
from vs_drivers.hses_emulator import GantryKinematics, HsesEmulator

ROOT = Path(__file__).resolve().parent.parent


def hx(text: str) -> bytes:
    return bytes.fromhex(text.replace(" ", ""))


# Header part: "YERC" | header size 0x0020 | data size | reserved 3 | division 1 (robot) | ACK | request id |
# block number | reserved "99999999". Request sub-header: command | instance | attribute | service | padding.
STATUS_READ_REQUEST = hx("59455243 2000 0000 03 01 00 05 00000000 3939393939393939 7200 0100 00 01 0000")
# Servo on: command 0x83, instance 2 (servo), attribute 1, Set_Attribute_Single; data 1 = ON (2 = OFF).
SERVO_ON_REQUEST = hx("59455243 2000 0400 03 01 00 2a 00000000 3939393939393939 8300 0200 01 10 0000 01000000")
# Answer sub-header: service + 0x80 | status | added status size | padding | added status | padding.
# Status data: word 1 = running (bit 3) | play (bit 6) | remote (bit 7);
# word 2 = command hold (bit 3) | servo on (bit 6).
STATUS_ANSWER = hx("59455243 2000 0800 03 01 01 05 00000080 3939393939393939 81 00 00 00 0000 0000"
                   " c8000000 48000000")
# A refused move: status 0x1F, added status size 1 (one word), added status 0x2010 "manipulator operating".
MOVE_REFUSED_ANSWER = hx("59455243 2000 0000 03 01 01 07 00000080 3939393939393939 82 1f 01 00 1020 0000")
# Robot position data (0x75, pulse): type 0, form, tool, user coordinate, extended form, then 8 axes.
POSITION_ANSWER = hx("59455243 2000 3400 03 01 01 09 00000080 3939393939393939 81 00 00 00 0000 0000"
                     " 00000000 00000000 00000000 00000000 00000000"
                     " 39300000 cf2bffff 905f0100 00000000 ffffffff ffffff7f 00000000 00000000")
# Move instruction 0x8A, instance 2 (straight absolute), attribute 1, Set_Attribute_All. Data: robot 1,
# station 0, speed type 1 (V, 0.1 mm/s), speed 1000 = 100 mm/s, coordinate 16 (base), x 300000 um,
# y -100000 um, z 450000 um, Rx 1800000 (180 deg in 1e-4 deg), Ry 0, Rz -900000 (-90 deg), 2 reserved,
# type, expanded type, tool, user coordinate, 3 base axes, 6 station axes.
CARTESIAN_MOVE_REQUEST = hx(
    "59455243 2000 6800 03 01 00 10 00000000 3939393939393939 8a00 0200 01 02 0000"
    " 01000000 00000000 01000000 e8030000 10000000"
    " e0930400 6079feff d0dd0600 40771b00 00000000 6044f2ff 00000000 00000000"
    " 00000000 00000000 00000000 00000000" + " 00000000" * 9)
# Move instruction 0x8B, instance 1 (link absolute). Data: robot 1, station 0, speed type 0 (0.01 %),
# speed 2500 = 25 %, 8 axis pulses (10000, -5000, 0, 0, 90000, 0, 0, 0), tool, 3 base axes, 6 station axes.
PULSE_MOVE_REQUEST = hx(
    "59455243 2000 5800 03 01 00 11 00000000 3939393939393939 8b00 0100 01 02 0000"
    " 01000000 00000000 00000000 c4090000"
    " 10270000 78ecffff 00000000 00000000 905f0100 00000000 00000000 00000000"
    " 00000000" + " 00000000" * 9)

PULSES_PER_RAD = 1000.0 * 180.0 / math.pi  # HP3JC: 1000 pulses per degree (seed, Chapter 3 introduction)


def with_id(datagram: bytes, request_id: int) -> bytes:
    return datagram[:11] + bytes([request_id]) + datagram[12:]


# --- codec round trips against the hand-written layouts ----------------------------------------------------

def test_status_read_request_layout():
    req = hses.Request(hses.CMD_STATUS_READ, 1, 0, hses.GET_ATTRIBUTE_ALL, request_id=5)
    assert hses.encode_request(req) == STATUS_READ_REQUEST
    assert hses.decode_request(STATUS_READ_REQUEST) == req


def test_servo_request_layout():
    req = hses.Request(hses.CMD_HOLD_SERVO, hses.SERVO, 1, hses.SET_ATTRIBUTE_SINGLE, 0x2A,
                       hses.encode_int32(hses.SWITCH_ON))
    assert hses.encode_request(req) == SERVO_ON_REQUEST
    assert hses.decode_request(SERVO_ON_REQUEST) == req


def test_status_answer_layout():
    answer = hses.decode_answer(STATUS_ANSWER)
    assert (answer.service, answer.request_id, answer.status, answer.block_number) == (0x81, 5, 0, 0x80000000)
    status = hses.decode_status_data(answer.data)
    assert status == hses.ControllerStatus(running=True, play=True, remote=True, hold_command=True, servo_on=True)
    assert status.hold and not status.alarm and not status.error
    assert hses.encode_answer(hses.Answer(0x81, 5, data=hses.encode_status_data(status))) == STATUS_ANSWER


def test_each_status_flag_has_its_own_bit():
    names = [f.name for f in hses.ControllerStatus.__dataclass_fields__.values()]
    words = [int.from_bytes(hses.encode_status_data(hses.ControllerStatus(**{n: True})), "little") for n in names]
    assert all(w and w & (w - 1) == 0 for w in words)  # one bit each
    assert len(set(words)) == len(names)
    for n in names:
        assert hses.decode_status_data(hses.encode_status_data(hses.ControllerStatus(**{n: True}))) == \
            hses.ControllerStatus(**{n: True})


def test_refusal_answer_layout():
    answer = hses.decode_answer(MOVE_REFUSED_ANSWER)
    assert (answer.service, answer.status, answer.added_status_size, answer.added_status) == (0x82, 0x1F, 1, 0x2010)
    assert hses.encode_answer(hses.Answer(0x82, 7, 0x1F, 0x2010, 1)) == MOVE_REFUSED_ANSWER


def test_position_answer_layout():
    position = hses.decode_position_data(hses.decode_answer(POSITION_ANSWER).data)
    assert position == hses.PositionData(0, 0, 0, 0, 0, (12345, -54321, 90000, 0, -1, 2**31 - 1, 0, 0))
    assert hses.encode_answer(hses.Answer(0x81, 9, data=hses.encode_position_data(position))) == POSITION_ANSWER


def test_cartesian_move_layout_and_units():
    pose = hses.cartesian_to_protocol([0.3, -0.1, 0.45], [math.pi, 0.0, -math.pi / 2])
    assert pose == (300000, -100000, 450000, 1800000, 0, -900000)
    np.testing.assert_allclose(hses.protocol_to_cartesian(pose), [0.3, -0.1, 0.45, math.pi, 0, -math.pi / 2])
    move = hses.CartesianMove(hses.SPEED_LINEAR, 1000, pose)
    req = hses.Request(hses.CMD_MOVE_CARTESIAN, hses.MOVE_STRAIGHT_ABSOLUTE, 1, hses.SET_ATTRIBUTE_ALL, 0x10,
                       hses.encode_cartesian_move(move))
    assert hses.encode_request(req) == CARTESIAN_MOVE_REQUEST
    assert hses.decode_cartesian_move(hses.decode_request(CARTESIAN_MOVE_REQUEST).data) == move


def test_pulse_move_layout_and_units():
    pulses = hses.radians_to_pulses(np.radians([10, -5, 0, 0, 90, 0]), [PULSES_PER_RAD] * 6)
    assert list(pulses) == [10000, -5000, 0, 0, 90000, 0]
    move = hses.PulseMove(hses.SPEED_PERCENT, 2500, tuple(int(p) for p in pulses) + (0, 0))
    req = hses.Request(hses.CMD_MOVE_PULSE, hses.MOVE_LINK_ABSOLUTE, 1, hses.SET_ATTRIBUTE_ALL, 0x11,
                       hses.encode_pulse_move(move))
    assert hses.encode_request(req) == PULSE_MOVE_REQUEST
    assert hses.decode_pulse_move(hses.decode_request(PULSE_MOVE_REQUEST).data) == move


def _patch(datagram: bytes, offset: int, new: bytes) -> bytes:
    return datagram[:offset] + new + datagram[offset + len(new):]


@pytest.mark.parametrize("datagram, field", [
    (STATUS_ANSWER[:31], "length"),
    (_patch(STATUS_ANSWER, 0, b"YERD"), "identifier"),
    (_patch(STATUS_ANSWER, 4, hx("2100")), "header size"),
    (_patch(STATUS_ANSWER, 6, hx("0900")), "data size"),
    (STATUS_ANSWER[:-1], "data size"),
    (_patch(STATUS_ANSWER, 9, hx("07")), "division"),
    (_patch(STATUS_ANSWER, 10, hx("00")), "ACK"),
    (_patch(STATUS_ANSWER, 12, hx("05000000")), "block number"),
    (_patch(STATUS_ANSWER, 24, hx("01")), "service"),
    (_patch(STATUS_ANSWER, 26, hx("03")), "added status size"),
    (_patch(STATUS_ANSWER, 25, hx("1f")), "added status size"),
    (_patch(MOVE_REFUSED_ANSWER, 25, hx("00")), "added status size"),
])
def test_malformed_answer_names_the_field(datagram, field):
    with pytest.raises(HsesProtocolError, match=f"^{field}:") as info:
        hses.decode_answer(datagram)
    assert info.value.field == field


def test_answer_must_echo_request():
    req = hses.decode_request(STATUS_READ_REQUEST)
    hses.validate_answer_for(req, hses.decode_answer(STATUS_ANSWER))
    with pytest.raises(hses.HsesStaleAnswer, match="request id"):
        hses.validate_answer_for(req, hses.decode_answer(with_id(STATUS_ANSWER, 4)))
    with pytest.raises(HsesProtocolError, match="service echo"):
        hses.validate_answer_for(req, hses.decode_answer(_patch(STATUS_ANSWER, 24, hx("8e"))))
    with pytest.raises(HsesProtocolError, match="status data size"):
        hses.decode_status_data(bytes(4))


# --- client against the emulator ------------------------------------------------------------------------

@pytest.fixture
def emulator():
    with HsesEmulator() as emu:
        yield emu


def make_client(emulator: HsesEmulator, **kw) -> HsesClient:
    host, port = emulator.address
    return HsesClient(host, port, timeout_s=kw.pop("timeout_s", 0.1), retries=kw.pop("retries", 2), **kw)


@pytest.fixture
def client(emulator):
    with make_client(emulator) as c:
        yield c


@pytest.fixture
def silent_port():
    """A bound UDP socket that never answers: what a client sees of a dead controller."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(1.0)
    yield sock
    sock.close()


def test_servo_on_and_off(client):
    assert not client.status().servo_on
    client.servo(True)
    assert client.status().servo_on
    client.servo(False)
    assert not client.status().servo_on


def test_move_takes_time_then_position_equals_target(client):
    client.servo(True)
    target = np.array([4500, -1500, 1000, 0, 4500, 0])  # 10 %: axis 1 needs 4500 / 15000 = 0.3 s
    t0 = time.monotonic()
    client.move_joints(target, speed_percent=10)
    assert client.status().running
    assert not np.array_equal(client.read_position(), target)
    final = client.wait_until_idle(timeout_s=2.0)
    assert time.monotonic() - t0 >= 0.3
    assert not final.running and final.servo_on
    np.testing.assert_array_equal(client.read_position("pulse"), target)


def test_move_while_running_is_refused_and_not_executed(client, emulator):
    client.servo(True)
    first = np.array([4500, 0, 0, 0, 0, 0])
    client.move_joints(first, speed_percent=10)
    with pytest.raises(HsesCommandError) as info:
        client.move_joints([-4500, 0, 0, 0, 0, 0], speed_percent=10)
    assert (info.value.status, info.value.added_status, info.value.retransmitted) == (0x1F, 0x2010, False)
    client.wait_until_idle(timeout_s=2.0)
    np.testing.assert_array_equal(client.read_position(), first)
    assert emulator.accepted[hses.CMD_MOVE_PULSE] == 1


def test_move_with_servo_off_is_refused(client):
    with pytest.raises(HsesCommandError) as info:
        client.move_joints([1000, 0, 0, 0, 0, 0], speed_percent=50)
    assert info.value.added_status == 0x2070
    np.testing.assert_array_equal(client.read_position(), np.zeros(6))


def test_move_joints_in_radians_with_pulse_table(client):
    client.servo(True)
    ppr = [PULSES_PER_RAD, -PULSES_PER_RAD, PULSES_PER_RAD, PULSES_PER_RAD, PULSES_PER_RAD, PULSES_PER_RAD]
    q = np.radians([2.0, 1.5, -1.0, 3.0, -4.0, 5.0])
    client.move_joints(q, speed_percent=50, pulses_per_rad=ppr)
    client.wait_until_idle(timeout_s=2.0)
    pulses = client.read_position()
    np.testing.assert_array_equal(pulses, [2000, -1500, -1000, 3000, -4000, 5000])
    np.testing.assert_allclose(hses.pulses_to_radians(pulses, ppr), q, atol=0.5 / PULSES_PER_RAD)


def test_move_cartesian_runs_a_straight_line_to_the_target(client):
    client.servo(True)
    start = client.read_position("cartesian")
    np.testing.assert_allclose(start, GantryKinematics().origin)
    goal_xyz, goal_rpy = np.array([0.32, -0.01, 0.41]), np.array([0.1, 0.0, -0.2])
    t0 = time.monotonic()
    client.move_cartesian(goal_xyz, goal_rpy, speed_mm_s=100.0)  # 24.5 mm at 100 mm/s: 0.245 s
    samples = []
    while client.status().running:
        samples.append(client.read_position("cartesian")[:3])
    assert time.monotonic() - t0 >= 0.245
    length = np.linalg.norm(goal_xyz - start[:3])
    direction = (goal_xyz - start[:3]) / length
    along = np.array([np.dot(p - start[:3], direction) for p in samples])
    off_line = np.array([np.linalg.norm(p - start[:3] - a * direction) for p, a in zip(samples, along)])
    assert np.any((along > 0.2 * length) & (along < 0.8 * length))  # the path was seen mid-way
    assert np.all(off_line < 2e-6)  # on the straight segment, to the micrometre quantisation
    assert np.all(np.diff(along) >= -1e-6)  # never backwards
    final = client.read_position("cartesian")
    np.testing.assert_allclose(final[:3], goal_xyz, atol=1e-6)
    np.testing.assert_allclose(final[3:], goal_rpy, atol=0.5 / PULSES_PER_RAD)


def test_client_datagrams_match_documented_layouts(silent_port):
    # A dead controller: each call times out, but what the client sent is captured byte for byte.
    host, port = silent_port.getsockname()
    with HsesClient(host, port, timeout_s=0.02, retries=0) as c:
        for call, expected in [
            (lambda: c.servo(True), SERVO_ON_REQUEST),
            (lambda: c.status(), STATUS_READ_REQUEST),
            (lambda: c.move_cartesian([0.3, -0.1, 0.45], [math.pi, 0.0, -math.pi / 2], 100.0),
             CARTESIAN_MOVE_REQUEST),
            (lambda: c.move_joints(np.radians([10, -5, 0, 0, 90, 0]), 25.0, [PULSES_PER_RAD] * 6),
             PULSE_MOVE_REQUEST),
        ]:
            with pytest.raises(HsesTimeout):
                call()
            sent = silent_port.recv(2048)
            assert sent == with_id(expected, sent[11])


def test_timeout_after_all_retries_resends_the_same_datagram(silent_port):
    host, port = silent_port.getsockname()
    with HsesClient(host, port, timeout_s=0.05, retries=2) as c:
        t0 = time.monotonic()
        with pytest.raises(HsesTimeout, match="after 3 transmissions"):
            c.status()
        assert time.monotonic() - t0 >= 0.15
        assert (c.stats.sent, c.stats.retransmissions, c.stats.timeouts, c.stats.answers) == (3, 2, 3, 0)
    copies = {silent_port.recv(2048) for _ in range(3)}
    assert len(copies) == 1  # same request id on every retransmission


def test_dropped_answers_are_retried_then_time_out(client, emulator):
    emulator.inject("drop")
    assert client.status().play
    assert (client.stats.retransmissions, client.stats.timeouts) == (1, 1)
    emulator.inject("drop", count=3)
    with pytest.raises(HsesTimeout):
        client.status()
    assert client.stats.timeouts == 4


def test_lost_move_answer_is_reported_and_the_move_runs_once(client, emulator):
    client.servo(True)
    target = np.array([3000, 0, 0, 0, 0, 0])
    emulator.inject("drop")
    with pytest.raises(HsesCommandError) as info:
        client.move_joints(target, speed_percent=10)
    # The first transmission was executed; the retransmission found the robot running.
    assert info.value.added_status == 0x2010 and info.value.retransmitted
    client.wait_until_idle(timeout_s=2.0)
    np.testing.assert_array_equal(client.read_position(), target)
    assert emulator.accepted[hses.CMD_MOVE_PULSE] == 1


def test_answer_with_wrong_request_id_is_discarded(client, emulator):
    client.servo(True)
    emulator.inject("wrong_id")
    assert client.status().servo_on
    assert (client.stats.stale, client.stats.retransmissions, client.stats.malformed) == (1, 1, 0)


def test_stale_duplicate_answer_is_not_acted_on(client, emulator):
    client.servo(True)
    target = np.array([4500, 0, 0, 0, 0, 0])
    client.move_joints(target, speed_percent=10)
    mid = client.read_position()  # this client's previous answer: a position from mid-motion
    assert not np.array_equal(mid, target)
    with make_client(emulator) as observer:
        observer.wait_until_idle(timeout_s=2.0)
    emulator.inject("stale_duplicate")
    np.testing.assert_array_equal(client.read_position(), target)
    assert (client.stats.stale, client.stats.retransmissions) == (1, 0)


@pytest.mark.parametrize("fault", ["truncate", "bad_identifier"])
def test_corrupted_answer_is_rejected_and_counted(client, emulator, fault):
    client.servo(True)
    emulator.inject(fault)
    assert client.status().servo_on
    assert (client.stats.malformed, client.stats.retransmissions, client.stats.stale) == (1, 1, 0)


def test_alarm_stops_motion_and_refuses_moves_until_reset(client, emulator):
    client.servo(True)
    target = np.array([6000, 0, 0, 0, 0, 0])
    client.move_joints(target, speed_percent=10)
    assert client.status().running
    emulator.raise_alarm()
    status = client.wait_until_idle(timeout_s=1.0)
    assert status.alarm and not status.servo_on and not status.running
    stopped = client.read_position()
    assert 0 < stopped[0] < target[0]
    for command in (lambda: client.servo(True), lambda: client.move_joints(target, 10)):
        with pytest.raises(HsesCommandError) as info:
            command()
        assert info.value.added_status == 0x2060
    client.reset_alarm()
    assert not client.status().alarm
    client.servo(True)
    client.move_joints(target, speed_percent=50)
    client.wait_until_idle(timeout_s=2.0)
    np.testing.assert_array_equal(client.read_position(), target)


def test_hold_stops_motion_and_refuses_moves(client):
    client.servo(True)
    client.move_joints([6000, 0, 0, 0, 0, 0], speed_percent=10)
    client.hold(True)
    status = client.status()
    assert status.hold and not status.running and status.servo_on
    with pytest.raises(HsesCommandError) as info:
        client.move_joints([0, 0, 0, 0, 0, 0], speed_percent=10)
    assert info.value.added_status == 0x2050
    client.hold(False)
    client.move_joints([0, 0, 0, 0, 0, 0], speed_percent=100)
    client.wait_until_idle(timeout_s=1.0)
    np.testing.assert_array_equal(client.read_position(), np.zeros(6))


def test_undefined_command_is_refused(client):
    with pytest.raises(HsesCommandError) as info:
        client.transact(0x99, 1, 0, hses.GET_ATTRIBUTE_ALL)
    assert info.value.status == hses.STATUS_UNDEFINED_COMMAND


@pytest.mark.parametrize("datagram, added_status", [
    (_patch(STATUS_READ_REQUEST, 0, b"YERD"), 0xE4A6),
    (_patch(STATUS_READ_REQUEST, 10, hx("01")), 0xE4A2),
    (STATUS_READ_REQUEST + b"\x00", 0xE4A7),
    (_patch(STATUS_READ_REQUEST, 12, hx("01000000")), 0xE4A1),
])
def test_emulator_answers_malformed_requests_with_format_errors(emulator, datagram, added_status):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(1.0)
        sock.sendto(datagram, emulator.address)
        answer = hses.decode_answer(sock.recv(2048))
    assert (answer.request_id, answer.status, answer.added_status) == (5, 0x1F, added_status)


@pytest.mark.parametrize("call", [
    lambda c: c.move_joints([1.5, 0, 0, 0, 0, 0], 10),
    lambda c: c.move_joints([0, 0, 0, 0, 0], 10),
    lambda c: c.move_joints([0] * 6, 0),
    lambda c: c.move_joints([0] * 6, 100.5),
    lambda c: c.move_joints([0.1] * 6, 10, pulses_per_rad=[PULSES_PER_RAD] * 5 + [0.0]),
    lambda c: c.move_cartesian([0.3, float("nan"), 0.4], [0, 0, 0], 100),
    lambda c: c.move_cartesian([0.3, 0.0, 0.4], [0, 0, 0], -1),
    lambda c: c.read_position("euler"),
    lambda c: c.reset_alarm("everything"),
])
def test_bad_arguments_raise_value_error_before_sending(silent_port, call):
    host, port = silent_port.getsockname()
    with HsesClient(host, port, timeout_s=0.02, retries=0) as c:
        with pytest.raises(ValueError):
            call(c)
        assert c.stats.sent == 0


def test_emulator_runs_standalone():
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(str(ROOT / "src" / p) for p in ("vs_drivers", "vs_common", "vs_runtime")))
    proc = subprocess.Popen([sys.executable, "-m", "vs_drivers.hses_emulator", "--port", "0"],
                            stdout=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()
        port = int(line.rsplit(":", 1)[1])
        with HsesClient("127.0.0.1", port, timeout_s=0.5, retries=2) as c:
            status = c.status()
        assert status.remote and not status.servo_on
    finally:
        proc.terminate()
        proc.wait(timeout=5)
