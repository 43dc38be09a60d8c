"""P2OS / ARCOS client against the Pioneer emulator on a pty, plus the pure codec functions."""
import math
import random
import time

import pytest
import serial

from vs_drivers import arcos
from vs_drivers.emulators import PioneerEmulator


@pytest.fixture
def robot():
    """Factory: start an emulator (kwargs as PioneerEmulator) and a client on its pty."""
    made = []

    def make(client_kwargs=None, **emulator_kwargs):
        emu = PioneerEmulator(**emulator_kwargs).start()
        port = serial.Serial(emu.slave_path, 9600)
        made.append((emu, port))
        return emu, arcos.ArcosClient(port, **(client_kwargs or {}))

    yield make
    for emu, port in made:
        port.close()
        emu.stop()


# Tests about framing or counters, not timing, run a faster SIP cycle to stay short.
FAST_CYCLE_S = 0.04


def connected(robot, enable=True, **emulator_kwargs):
    emu, client = robot(**emulator_kwargs)
    client.connect()
    client.open()
    if enable:
        client.enable_motors(True)
    return emu, client


# --------------------------------------------------------------------------- codec


def test_command_packets_match_hand_computed_bytes():
    # SYNC0 is the manual's own example: FA FB 03 00 00 00.
    assert arcos.encode_command(arcos.SYNC0) == bytes.fromhex("fafb03000000")
    # OPEN: one data byte, odd count -> XORed into the low byte: 0x0001.
    assert arcos.encode_command(arcos.OPEN) == bytes.fromhex("fafb03010001")
    # ENABLE 1: data 04 3B 01 00 -> 0x043B + 0x0100 = 0x053B, MSB first.
    assert arcos.encode_command(arcos.ENABLE, 1) == bytes.fromhex("fafb06043b0100053b")
    # VEL -100: negative type 0x1B, magnitude 100 = 0x0064 LSB first; 0x0B1B + 0x6400 = 0x6F1B.
    assert arcos.encode_command(arcos.VEL, -100) == bytes.fromhex("fafb060b1b64006f1b")
    # String argument: 0x2B, length, bytes. Data 0F 2B 02 41 42: 0x0F2B + 0x0241 = 0x116C, ^ 0x42 = 0x112E.
    assert arcos.encode_command(15, b"AB") == bytes.fromhex("fafb070f2b024142112e")


@pytest.mark.parametrize("cmd, arg", [(256, None), (-1, None), (11, 70000), (11, -65536), (11, True), (11, 1.5),
                                      (3, b"x" * 196)])
def test_encode_command_rejects_bad_input(cmd, arg):
    with pytest.raises(ValueError):
        arcos.encode_command(cmd, arg)


def test_decode_int_argument_inverts_encoding():
    for value in (0, 1, 300, -300, 65535, -65535):
        data = arcos.encode_command(arcos.VEL, value)[3:-2]
        assert arcos.decode_int_argument(data) == value


def random_packets(rng, n):
    return [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 60))) for _ in range(n)]


def test_parser_recovers_every_packet_from_random_chunks_and_garbage():
    rng = random.Random(3)
    packets = random_packets(rng, 60)
    stream = bytearray()
    garbage = 0
    for data in packets:
        junk = bytes(rng.choice([0x00, 0x11, 0xFB, 0x7F, 0xFE]) for _ in range(rng.randrange(0, 6)))
        garbage += len(junk)
        stream += junk + arcos.encode_packet(data)
    parser = arcos.PacketParser()
    out = []
    i = 0
    while i < len(stream):
        step = rng.randrange(1, 17)
        out += parser.feed(bytes(stream[i : i + step]))
        i += step
    assert out == packets
    assert parser.garbage_bytes == garbage
    assert parser.rejected == 0


def test_parser_never_yields_a_packet_with_a_flipped_bit():
    good = [arcos.encode_packet(bytes([0x32, 10, 20, 30, 40, 50])), arcos.encode_packet(b"\x00")]
    original = [g[3:-2] for g in good]
    first = good[0]
    for bit in range(8 * len(first)):
        damaged = bytearray(first)
        damaged[bit // 8] ^= 1 << (bit % 8)
        parser = arcos.PacketParser()
        # Enough good packets behind it to fill any byte count the flip may have made.
        out = parser.feed(bytes(damaged) + 50 * good[1])
        assert all(p in original for p in out), f"bit {bit}: accepted a corrupted packet"
        assert out.count(original[1]) == 50, f"bit {bit}: lost a good packet behind the damaged one"
        if 3 * 8 <= bit < 8 * (len(first) - 2):  # a data bit: must be a checksum failure
            assert parser.bad_checksum == 1 and original[0] not in out


def test_parser_classifies_length_truncation_and_fake_headers():
    good = arcos.encode_packet(b"\x32hello")
    parser = arcos.PacketParser()
    assert parser.feed(b"\xfa\xfb\x02" + good) == [b"\x32hello"]  # count below minimum
    assert parser.feed(b"\xfa\xfb\xfa" + good) == [b"\x32hello"]  # count above 200
    assert parser.bad_length == 2
    assert parser.feed(good[:6] + good) == [b"\x32hello"]  # a cut packet running into the next
    assert parser.truncated == 1
    assert parser.feed(b"\xfa\xfb\x05" + good) == [b"\x32hello"]  # a fake header swallowing a real one
    assert parser.truncated == 2
    assert parser.bad_checksum == 0


def sip_bytes(x=0, y=0, th=0, left=0, right=0, battery=125, stall=(0, 0), control=0, flags=0, compass=0,
              sonar=(), tail=(0, 0, 0, 0, 0), status=arcos.SIP_STOPPED):
    def le(v):
        v &= 0xFFFF
        return bytes([v & 0xFF, v >> 8])

    body = bytes([status]) + le(x) + le(y) + le(th) + le(left) + le(right) + bytes([battery, *stall])
    body += le(control) + le(flags) + bytes([compass, len(sonar)])
    for number, rng in sonar:
        body += bytes([number]) + le(rng)
    return body + bytes(tail)


def test_parse_sip_converts_p2dx_units_to_si():
    p = arcos.P2DX
    data = sip_bytes(x=1000, y=0x7FFF, th=1024, left=-100, right=100, battery=131, stall=(0b00000101, 0b00000011),
                     control=-1024, flags=1, compass=45, sonar=((3, 1000), (7, 2000)), tail=(1, 2, 3, 4, 5),
                     status=arcos.SIP_MOVING)
    sip = arcos.parse_sip(data, p)
    assert sip.moving and sip.motors_enabled
    assert sip.x_m == pytest.approx(1000 * 0.84e-3)
    assert sip.y_m == pytest.approx(-1 * 0.84e-3)  # 0x7FFF is -1 in 15-bit two's complement
    assert sip.theta_rad == pytest.approx(1024 * 0.001534)
    assert sip.control_rad == pytest.approx(-1024 * 0.001534)
    assert (sip.left_mps, sip.right_mps, sip.v_mps) == pytest.approx((-0.1, 0.1, 0.0))
    assert sip.w_radps == pytest.approx(100 * 0.0056)  # (R - L) / 2 * DiffConvFactor
    assert sip.battery_v == pytest.approx(13.1)
    assert sip.left_stall and sip.right_stall
    assert (sip.rear_bumpers, sip.front_bumpers) == (0b10, 0b1)
    assert sip.compass_deg == 90.0
    assert sip.sonar_m == pytest.approx({3: 0.268, 7: 0.536})
    assert (sip.grip_state, sip.anport, sip.analog, sip.digin, sip.digout) == (1, 2, 3, 4, 5)
    assert arcos.parse_sip(sip_bytes(compass=255)).compass_deg is None


def test_parse_sip_rejects_wrong_type_and_length():
    with pytest.raises(ValueError, match="standard SIP"):
        arcos.parse_sip(b"\x20" + sip_bytes()[1:])
    with pytest.raises(ValueError, match="needs"):
        arcos.parse_sip(sip_bytes(sonar=((1, 5),))[:-2])


@pytest.mark.parametrize("bits", [15, 16])
def test_odometry_unwraps_counter_rollover_both_ways(bits):
    params = arcos.RobotParams("test", 1.0, 0.001534, 1.0, 0.0056, 1.0, 2200.0, 500.0, pos_bits=bits)
    top = (1 << bits) - 1
    odo = arcos.Odometry(params)
    forward = [top - 100, top - 40, 20, 90]  # crosses top -> 0
    xs = [odo.update(r, 0)[0] for r in forward]
    start = arcos.sign_extend(top - 100, bits) * 1e-3
    assert xs == pytest.approx([start, start + 0.060, start + 0.121, start + 0.191])
    odo.reset()
    backward = [30, 5, top - 10, top - 200]  # crosses 0 -> top
    xs = [odo.update(0, r)[1] for r in backward]
    assert xs == pytest.approx([0.030, 0.005, -0.011, -0.201])


# --------------------------------------------------------------------------- handshake


def test_handshake_returns_sync2_strings_and_picks_model_params(robot):
    emu, client = robot()
    t0 = time.monotonic()
    info = client.connect()
    assert info == arcos.RobotInfo("MARCO", "Pioneer", "P2DX")
    assert client.params is arcos.ROBOT_PARAMS["p2dx"]
    assert time.monotonic() - t0 < 0.5
    sip = client.open()
    assert emu.state == PioneerEmulator.CONNECTED
    assert not sip.motors_enabled  # P2OS opens with the motors disabled


def test_handshake_with_silent_robot_fails_clearly_within_timeout(robot):
    emu, client = robot()
    emu.set_silent(True)
    t0 = time.monotonic()
    with pytest.raises(arcos.ArcosConnectionError, match="no SYNC0 echo"):
        client.connect(timeout_s=0.6, step_timeout_s=0.2)
    assert 0.6 <= time.monotonic() - t0 < 1.0


def test_handshake_closes_a_session_left_open(robot):
    emu, client = connected(robot, enable=False)
    fresh = arcos.ArcosClient(client._port)  # a restarted host program on the same line
    assert fresh.connect().name == "MARCO"
    fresh.open()
    assert emu.state == PioneerEmulator.CONNECTED
    assert (arcos.CLOSE, None) in emu.commands_applied


def test_unknown_subclass_needs_explicit_params(robot):
    emu, client = robot(info=arcos.RobotInfo("X", "Pioneer", "P9ZZ"))
    with pytest.raises(arcos.ArcosConnectionError, match="P9ZZ"):
        client.connect()


def test_commands_need_an_open_connection(robot):
    emu, client = robot()
    with pytest.raises(arcos.ArcosError, match="connect"):
        client.open()
    with pytest.raises(arcos.ArcosError, match="open"):
        client.set_velocity(0.1, 0.0)


# --------------------------------------------------------------------------- motion


def test_velocity_is_ignored_until_motors_are_enabled(robot):
    emu, client = connected(robot, enable=False, cycle_s=FAST_CYCLE_S)
    client.set_velocity(0.3, 0.0)
    for _ in range(3):
        sip = client.poll()
    assert not sip.moving and emu.true_pose() == (0.0, 0.0, 0.0)


def test_drive_moves_robot_and_odometry_matches_true_pose(robot):
    emu, client = connected(robot)
    cmd = client.set_velocity(0.3, 0.2)
    # RVEL is whole deg/s: 0.2 rad/s = 11.46 deg/s is sent as 11 deg/s.
    assert cmd == arcos.VelocityCommand(0.3, math.radians(11), False)
    sips = [client.wait_for(lambda s: s.moving, 0.5)]
    while len(sips) < 6:
        sips.append(client.poll())
    for s in sips[2:]:
        assert s.v_mps == pytest.approx(0.3, abs=1e-3)
        # Wheel speeds are whole mm/s: (R - L) / 2 is within 0.5 mm/s of w / DiffConvFactor.
        assert s.w_radps == pytest.approx(cmd.w_radps, abs=0.5 * 0.0056 + 1e-9)
    client.set_velocity(0.0, 0.0)
    final = client.wait_for(lambda s: not s.moving, 0.5)
    x, y, th = emu.true_pose()
    assert th > 0.05 and x > 0.1 and y > 0.0  # drove forward turning left
    assert final.x_m == pytest.approx(x, abs=0.5e-3)  # half a 0.84 mm unit
    assert final.y_m == pytest.approx(y, abs=0.5e-3)
    assert final.theta_rad == pytest.approx(th, abs=0.5 * 0.001534 + 1e-6)
    # Unicycle from rest on a circle of radius v / w (one tick may have run VEL before RVEL).
    radius = cmd.v_mps / cmd.w_radps
    assert math.hypot(x, y - radius) == pytest.approx(radius, abs=5e-3)


def test_velocity_limits_clamp_and_report(robot):
    emu, client = robot(client_kwargs={"max_speed_mps": 0.5, "max_turn_radps": 1.0})
    client.connect()
    client.open()
    cmd = client.set_velocity(2.0, -10.0)
    assert cmd == arcos.VelocityCommand(0.5, -math.radians(57), True)
    assert client.clamped_commands == 1
    assert not client.set_velocity(0.1, 0.1).clamped
    with pytest.raises(ValueError, match="finite"):
        client.set_velocity(float("nan"), 0.0)


def test_acceleration_ramps_and_e_stop_overrides_deceleration(robot):
    emu, client = connected(robot)
    client.set_acceleration(1.0, 0.5)  # 0.1 m/s up and 0.05 m/s down per 100 ms cycle
    client.set_velocity(0.3, 0.0)
    first = client.wait_for(lambda s: s.moving, 0.5)
    assert first.v_mps == pytest.approx(0.1, abs=1e-3)
    client.wait_for(lambda s: abs(s.v_mps - 0.3) < 1e-3, 1.0)
    client.stop()
    braking = client.wait_for(lambda s: s.v_mps < 0.3 - 1e-3, 0.5)
    assert braking.v_mps == pytest.approx(0.25, abs=1e-3)
    client.e_stop()
    stopped = client.wait_for(lambda s: not s.moving, 0.3)
    assert stopped.v_mps == 0.0 and stopped.motors_enabled
    assert emu.velocity() == (0.0, 0.0)


def test_watchdog_stops_the_robot_after_2_s_without_commands(robot):
    emu, client = connected(robot)
    assert emu.watchdog_s == 2.0
    client.set_velocity(0.2, 0.0)
    last_command = time.monotonic()
    last_moving = None
    while True:
        sip = client.poll()
        if not sip.moving:
            stopped_at = time.monotonic() - last_command
            break
        last_moving = time.monotonic() - last_command
        assert last_moving < 3.0, "watchdog never tripped"
    assert last_moving >= 1.8
    assert 2.0 <= stopped_at <= 2.4
    # P2OS: the drives resume on the next client packet.
    client.pulse()
    assert client.wait_for(lambda s: s.moving, 0.5).v_mps == pytest.approx(0.2, abs=1e-3)


def test_pulses_keep_the_robot_alive(robot):
    """Pulses a third of the watchdog apart keep the drives on for three watchdog periods; without them
    the watchdog stops the robot. Paced by the clock, not by SIP counts, so that a loaded machine's late
    SIPs do not stretch the gaps between pulses past the watchdog."""
    watchdog = 0.6
    emu, client = connected(robot, watchdog_s=watchdog)
    client.set_velocity(0.2, 0.0)
    client.wait_for(lambda s: s.moving, 0.5)
    start = last_pulse = time.monotonic()
    while time.monotonic() - start < 3 * watchdog:
        assert client.poll().moving
        if time.monotonic() - last_pulse >= watchdog / 3:
            client.pulse()
            last_pulse = time.monotonic()
    client.pulse()
    t0 = time.monotonic()
    client.wait_for(lambda s: not s.moving, 2 * watchdog)
    assert 0.5 * watchdog <= time.monotonic() - t0 <= watchdog + 0.25


@pytest.mark.parametrize("pose, v, axis", [
    ((-0.15, 0.0, 0.0), 1.0, 0),  # raw counter rolls 0x7FFF -> 0 at x = 0
    ((13.70, 0.0, 0.0), 1.0, 0),  # 15-bit two's complement flips sign at +13.76 m
    ((0.0, -13.70, math.pi / 2), -1.0, 1),  # ... and at -13.76 m, on y
])
def test_odometry_follows_position_counter_rollover(robot, pose, v, axis):
    emu, client = connected(robot, initial_pose=pose, cycle_s=FAST_CYCLE_S)
    goal = pose[axis] + 0.25 * v * (math.cos(pose[2]), math.sin(pose[2]))[axis]  # |v| = 1 m/s
    raw, single, unwrapped = [], [], []
    s = client.poll()
    client.set_velocity(v, 0.0)
    while True:
        raw.append((s.x_raw, s.y_raw)[axis])
        single.append(arcos.sign_extend(raw[-1], 15) * arcos.P2DX.dist_conv_mm / 1000.0)
        unwrapped.append((s.x_m, s.y_m)[axis])
        if abs(emu.true_pose()[axis] - pose[axis]) >= 0.25:
            break
        assert len(raw) < 50, "the robot does not drive"
        s = client.poll()
    client.set_velocity(0.0, 0.0)
    final = client.wait_for(lambda s: not s.moving, 0.5)
    raw_jump = max(abs(b - a) for a, b in zip(raw, raw[1:]))  # units
    single_jump = max(abs(b - a) for a, b in zip(single, single[1:]))  # m
    assert raw_jump > 30000 or single_jump > 20.0, "no roll-over happened in the run"
    assert all(abs(b - a) < 0.15 for a, b in zip(unwrapped, unwrapped[1:]))
    assert (final.x_m, final.y_m)[axis] == pytest.approx(emu.true_pose()[axis], abs=0.5e-3)
    assert (final.x_m, final.y_m)[axis] == pytest.approx(goal, abs=0.15)


# --------------------------------------------------------------------------- faults


def test_corrupted_sips_are_rejected_counted_and_never_used(robot):
    emu, client = connected(robot, cycle_s=FAST_CYCLE_S)
    client.set_velocity(0.2, 0.0)
    client.wait_for(lambda s: s.moving, 0.5)
    emu.corrupt_next(3)  # XPOS high byte flipped: a 3.4 m jump if it were believed
    xs = [client.poll().x_m for _ in range(6)]
    assert client.bad_checksum == 3
    assert all(0 < b - a < 0.05 for a, b in zip(xs, xs[1:]))
    client.set_velocity(0.0, 0.0)
    final = client.wait_for(lambda s: not s.moving, 0.5)
    assert final.x_m == pytest.approx(emu.true_pose()[0], abs=0.5e-3)


def test_truncated_sip_is_rejected_and_the_next_one_recovered(robot):
    emu, client = connected(robot, cycle_s=FAST_CYCLE_S)
    client.poll()
    before = client.sips_received
    emu.truncate_next(1)
    client.wait_for(lambda s: client.sips_received >= before + 3, 1.0)
    assert client.truncated == 1 and client.bad_checksum == 0 and client.bad_length == 0


def test_garbage_between_packets_is_skipped_and_counted(robot):
    emu, client = connected(robot, cycle_s=FAST_CYCLE_S)
    client.poll()
    before = client.garbage_bytes
    emu.inject_garbage(b"\x00\xfa\x12\xfa\xfa\x55\xfb")
    n = client.sips_received
    client.wait_for(lambda s: client.sips_received >= n + 2, 0.5)
    assert client.garbage_bytes - before == 7
    assert client.rejected_packets == 0
    emu.inject_garbage(b"\xfa\xfb\x05")  # a fake header that swallows the start of a real SIP
    n = client.sips_received
    client.wait_for(lambda s: client.sips_received >= n + 2, 0.5)
    assert client.truncated == 1


def test_robot_never_acts_on_corrupted_commands(robot):
    emu, client = connected(robot, cycle_s=FAST_CYCLE_S)
    port = client._port
    bad = bytearray(arcos.encode_command(arcos.VEL, 300))
    bad[4] ^= 0x01  # 300 -> 301 mm/s, checksum now stale
    port.write(b"\x13\x37" + bytes(bad))
    for _ in range(3):
        assert not client.poll().moving
    assert emu.rx_parser.bad_checksum == 1 and emu.rx_parser.garbage_bytes >= 2
    assert all(cmd != arcos.VEL for cmd, _ in emu.commands_applied)
    port.write(arcos.encode_command(arcos.VEL, 300))
    assert client.wait_for(lambda s: s.moving, 0.5).v_mps == pytest.approx(0.3, abs=1e-3)
    assert (arcos.VEL, 300) in emu.commands_applied
