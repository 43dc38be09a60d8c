"""The CVS-1456 -> controller vision link (seed 002): frame codec, stream parser, and the receiver on a pty."""
from __future__ import annotations

import io
import math
import os
import random
import struct
import time
import tty

import pytest
from graph_helpers import wait_until

from vs_drivers import cvs_link
from vs_drivers.cvs_link import (CvsEmulator, FrameParser, Status, VisionFrame, VisionLink, decode_frame,
                                 encode_frame, seal)

SQUARE = ((512.0, 384.0), (542.0, 384.0), (542.0, 414.0), (512.0, 414.0))  # the target's circles, 30 px apart
IO_TIMEOUT = 2.0  # bound on every wait for bytes crossing the pty


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def body(seq=0, status=0, points=SQUARE, n=None, kind=cvs_link.KIND_BYTE, capture_us=0) -> bytes:
    """Frame content after the sync, built field by field: anything, including what encode_frame refuses."""
    n = len(points) if n is None else n
    return (struct.pack("<BHIBB", kind, seq, capture_us, status, n)
            + struct.pack(f"<{2 * len(points)}f", *(c for p in points for c in p)))


def frames_of(*seqs: int, points=SQUARE) -> list[bytes]:
    return [encode_frame(s, 1000 * s, Status.OK, points) for s in seqs]


def rejections(parser: FrameParser) -> int:
    c = parser.counters()
    return sum(c[k] for k in ("bad_kind", "bad_length", "bad_crc", "truncated", "bad_values", "repeated"))


# --------------------------------------------------------------------------- codec


def test_crc_is_ccitt_false_check_value_and_bitwise_definition():
    assert cvs_link.crc16_ccitt_false(b"123456789") == 0x29B1

    def bitwise(data: bytes) -> int:  # the definition the module docstring gives the LabVIEW programmer
        crc = 0xFFFF
        for b in data:
            crc ^= b << 8
            for _ in range(8):
                crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
                crc &= 0xFFFF
        return crc

    rng = random.Random(1)
    for n in (0, 1, 2, 9, 77):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert cvs_link.crc16_ccitt_false(data) == bitwise(data)


def test_documented_example_frame_is_what_the_encoder_sends():
    frame = encode_frame(1, 33333, Status.OK, SQUARE)
    assert len(frame) == 45 and frame[:2] == b"\xa5\x5a" and frame[-2:] == b"\x60\x55"
    assert frame.hex(" ") in " ".join(cvs_link.__doc__.split())
    # The layout table: offsets of seq, capture time, status, n, first u, CRC (LSB first).
    assert struct.unpack_from("<HIBBf", frame, 3) == (1, 33333, 0, 4, 512.0)
    assert struct.unpack_from("<H", frame, 43)[0] == cvs_link.crc16_ccitt_false(frame[2:43])


def test_round_trip_over_random_content():
    rng = random.Random(7)
    sent = []
    for seq in range(300):
        status = rng.choice(list(Status))
        n = rng.randrange(1 if status is Status.OK else 0, 9)
        points = tuple((f32(rng.uniform(-1e4, 1e4)), f32(rng.uniform(-1e4, 1e4))) for _ in range(n))
        capture = rng.randrange(2**32)
        frame = encode_frame(seq, capture, status, points)
        assert len(frame) == 13 + 8 * n
        expected = VisionFrame(seq, capture, status, points)
        assert decode_frame(frame) == expected
        sent.append((frame, expected))
    parser = FrameParser()
    assert parser.feed(b"".join(f for f, _ in sent)) == [e for _, e in sent]
    assert parser.counters()["frames"] == 300 and rejections(parser) == parser.counters()["garbage_bytes"] == 0


@pytest.mark.parametrize("seq, capture, status, points, match", [
    (65536, 0, Status.OK, SQUARE, "seq"),
    (-1, 0, Status.OK, SQUARE, "seq"),
    (True, 0, Status.OK, SQUARE, "seq"),
    (0, 2**32, Status.OK, SQUARE, "capture_us"),
    (0, 1.5, Status.OK, SQUARE, "capture_us"),
    (0, 0, 9, SQUARE, "status"),
    (0, 0, Status.OK, SQUARE * 2 + SQUARE[:1], "at most 8"),
    (0, 0, Status.OK, (), "without any point"),
    (0, 0, Status.OK, ((math.nan, 1.0),), "not finite"),
    (0, 0, Status.WRONG_COUNT, ((1.0, math.inf),), "not finite"),
    (0, 0, Status.OK, ((1e39, 1.0),), "float32"),
])
def test_encoder_refuses_what_a_receiver_would_reject(seq, capture, status, points, match):
    with pytest.raises(ValueError, match=match):
        encode_frame(seq, capture, status, points)


# --------------------------------------------------------------------------- stream parser


def test_garbage_stream_split_at_every_boundary_yields_exactly_the_valid_frames():
    rng = random.Random(11)
    # Garbage rich in sync and kind bytes, so false frame starts are common.
    alphabet = [0xA5, 0x5A, 0x11, 0x00, 0x04, 0xFF] + list(range(0, 256, 17))
    stream, garbage, expected = bytearray(), 0, []
    for seq in range(10):
        status = Status.OK if seq % 3 else Status.NO_PARTICLE
        points = SQUARE[: seq % 5] if status is Status.NO_PARTICLE else SQUARE[: 1 + seq % 4]
        junk = bytes(rng.choice(alphabet) for _ in range(rng.randrange(0, 14)))
        stream += junk + encode_frame(seq, seq, status, points)
        garbage += len(junk)
        expected.append(VisionFrame(seq, seq, status, points))
    tail = b"\x13\xa5\x5a\x11"  # a frame start that never completes
    stream += tail
    stream = bytes(stream)
    for k in range(len(stream) + 1):
        parser = FrameParser()
        out = parser.feed(stream[:k]) + parser.feed(stream[k:])
        assert out == expected, f"split at {k}"
        assert parser.counters()["garbage_bytes"] == garbage + 1 and parser.pending == len(tail) - 1
        assert parser.counters()["dropped"] == 0
    parser = FrameParser()
    assert [f for b in stream for f in parser.feed(bytes([b]))] == expected


@pytest.mark.parametrize("mask", [0x01, 0x80, 0xFF])
def test_a_damaged_byte_anywhere_is_never_accepted_and_the_next_frames_survive(mask):
    before, damaged, *after = frames_of(0, 1, 2, 3, 4)
    good = [decode_frame(f) for f in (before, *after)]
    for offset in range(len(damaged)):
        bad = bytearray(damaged)
        bad[offset] ^= mask
        parser = FrameParser()
        out = parser.feed(before + bytes(bad) + b"".join(after))
        assert out == good, f"byte {offset}"
        c = parser.counters()
        assert c["dropped"] == 1
        if offset < 2:  # sync destroyed: the frame is never seen, its bytes are garbage
            assert c["garbage_bytes"] == len(damaged) and rejections(parser) == 0
        else:
            assert rejections(parser) == 1
            if offset == 2:
                reason = "bad_kind"
            elif offset == 10:  # n: too many points, or 5 points whose span runs into the next frame
                reason = "truncated" if mask == 0x01 else "bad_length"
            else:
                reason = "bad_crc"
            assert c[reason] == 1, f"byte {offset}: {c}"


def test_rejections_are_classified_and_never_returned():
    parser = FrameParser(image_size=(1024, 768))
    ok = iter(frames_of(*range(100, 110), *range(111, 120)))

    def feed_bad_then_good(bad: bytes) -> list[int]:
        return [f.seq for f in parser.feed(bad + next(ok))]

    # A newer sender's frame (version 2): rejected on its header.
    assert feed_bad_then_good(seal(body(seq=1, kind=0x21))) == [100]
    # Nine points, CRC and all: rejected on the header, before its bytes are awaited.
    assert feed_bad_then_good(seal(body(seq=2, points=SQUARE * 2 + SQUARE[:1]))) == [101]
    assert parser.feed(seal(body(seq=3, n=255))[: cvs_link.HEADER_SIZE]) == [] and parser.pending == 0
    assert parser.counters()["bad_length"] == 2
    # A frame cut short running into the next one.
    assert feed_bad_then_good(encode_frame(4, 0, Status.OK, SQUARE)[:30]) == [102]
    assert parser.counters()["truncated"] == 1
    crc_flipped = bytearray(encode_frame(5, 0, Status.OK, SQUARE))
    crc_flipped[-1] ^= 0x10
    assert feed_bad_then_good(bytes(crc_flipped)) == [103]
    # Valid CRC, unusable content.
    for i, bad_body in enumerate((body(seq=6, points=((math.nan, 10.0),) + SQUARE[1:]),
                                  body(seq=7, status=Status.WRONG_COUNT, points=((10.0, -math.inf),)),
                                  body(seq=8, status=5),
                                  body(seq=9, points=()),
                                  body(seq=10, points=((1024.5, 10.0),)),
                                  body(seq=11, points=((10.0, -0.1),)))):
        assert feed_bad_then_good(seal(bad_body)) == [104 + i]
    # The image's very edges are inside.
    assert feed_bad_then_good(seal(body(seq=110, points=((1024.0, 768.0), (0.0, 0.0))))) == [110, 111]
    c = parser.counters()
    assert (c["bad_kind"], c["bad_crc"], c["bad_values"], c["frames"], c["dropped"]) == (1, 1, 6, 12, 0)
    # Rejected bad_values frames are skipped whole, not searched through as garbage.
    searched = (seal(body(kind=0x21)), seal(body(points=SQUARE * 2 + SQUARE[:1])),
                seal(body(n=255))[: cvs_link.HEADER_SIZE], encode_frame(4, 0, Status.OK, SQUARE)[:30], crc_flipped)
    assert c["garbage_bytes"] == sum(len(b) for b in searched)
    with pytest.raises(cvs_link.FrameError) as err:
        decode_frame(seal(body(status=5)))
    assert err.value.reason == "bad_values" and "status" in str(err.value)


def test_sequence_gaps_repeats_wrap_and_sender_restart_are_counted():
    wire = io.BytesIO()
    emu = CvsEmulator(wire, first_seq=65533)
    for _ in range(4):  # 65533, 65534, 65535, 0: the wrap is no gap
        emu.send(SQUARE)
    emu.skip_next(2)  # 1 and 2 lost
    emu.send(SQUARE)  # 3
    emu.repeat_next()
    emu.send(SQUARE)  # 3 again
    emu.send(SQUARE)  # 4
    parser = FrameParser()
    assert [f.seq for f in parser.feed(wire.getvalue())] == [65533, 65534, 65535, 0, 3, 4]
    c = parser.counters()
    assert (c["dropped"], c["repeated"], c["seq_resets"]) == (2, 1, 0)
    # The unit reboots and counts from 0 again: its first frame is withheld (it could be an old one),
    # the second confirms the restart and is served; no 65000 drops.
    restarted = CvsEmulator(io.BytesIO(), first_seq=0)
    assert parser.feed(restarted.send(SQUARE)) == []
    assert [f.seq for f in parser.feed(restarted.send(SQUARE))] == [1]
    c = parser.counters()
    assert (c["dropped"], c["out_of_order"], c["seq_resets"]) == (2, 1, 1)


def test_an_old_frame_come_again_is_never_served():
    """Sequence 10, 11, 10, 12, 10: each late 10 is an old frame come again, not a restart of the sender."""
    wire = io.BytesIO()
    emu = CvsEmulator(wire, first_seq=10)
    frames = [emu.send(SQUARE) for _ in range(3)]  # 10, 11, 12
    parser = FrameParser()
    served = [f.seq for chunk in (frames[0], frames[1], frames[0], frames[2], frames[0])
              for f in parser.feed(chunk)]
    assert served == [10, 11, 12]
    c = parser.counters()
    assert (c["out_of_order"], c["repeated"], c["seq_resets"], c["dropped"]) == (2, 0, 0, 0)


def test_emulator_faults_shape_the_bytes_as_asked():
    emu = CvsEmulator(io.BytesIO())
    whole = emu.send(SQUARE, capture_us=5)
    emu.corrupt_next(offset=5)
    flipped = emu.send(SQUARE, capture_us=5)
    assert flipped[5] == whole[5] ^ 0xFF and flipped[3] == whole[3] + 1
    emu.truncate_next(keep=7)
    emu.inject_garbage(b"xyz")
    assert emu.send(SQUARE, capture_us=5) == b"xyz" + whole[:3] + bytes([2]) + whole[4:7]
    assert len(emu.send(SQUARE)) == 45  # faults last for the frames asked, no more
    emu.truncate_next(keep=45)
    with pytest.raises(ValueError, match="whole"):
        emu.send(SQUARE)
    for fault in (emu.corrupt_next, emu.truncate_next, emu.repeat_next, emu.skip_next):
        with pytest.raises(ValueError, match="fault count"):
            fault(0)


# --------------------------------------------------------------------------- the receiver on a pty


class FakeClock:
    """The controller's monotonic clock, set by the test: ages are exact, not slept."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def pty_line():
    """Factory of pty pairs, a CvsEmulator writing into the master end: (emulator, slave path, master file)."""
    opened = []

    def make(**emulator_kwargs):
        master, slave = os.openpty()
        tty.setraw(slave)  # no byte translation even before the link opens it
        writer = os.fdopen(master, "wb", buffering=0)
        opened.append((writer, slave))
        return CvsEmulator(writer, **emulator_kwargs), os.ttyname(slave), writer

    yield make
    for writer, slave in opened:
        writer.close()
        os.close(slave)


@pytest.fixture
def links():
    made = []

    def make(path, **kwargs) -> VisionLink:
        made.append(VisionLink(path, 115200, 0.05, **kwargs))
        return made[-1]

    yield make
    for link in made:
        link.close()


def arrived(link: VisionLink, counter: str, value: int, what: str = "") -> None:
    wait_until(lambda: link.counters()[counter] >= value, IO_TIMEOUT, what or f"{counter} reaches {value}")
    assert link.counters()[counter] == value


def test_link_serves_fresh_frames_and_none_once_the_stream_stops(pty_line, links):
    clock = FakeClock(100.0)
    emu, path, _ = pty_line(clock=clock)
    link = links(path, clock=clock)
    assert link.latest(clock.t, 0.1) is None  # nothing received yet
    emu.send(SQUARE)
    arrived(link, "frames", 1)
    assert link.latest(100.0, 0.1) == VisionFrame(0, 0, Status.OK, SQUARE, received_s=100.0)
    clock.t = 100.5
    emu.send(SQUARE[1:] + SQUARE[:1])
    arrived(link, "frames", 2)
    assert link.latest(100.5, 0.25).seq == 1
    # The stream stops: the newest frame stays usable up to max_age, never beyond.
    assert link.latest(100.75, 0.25).seq == 1
    assert link.latest(100.7501, 0.25) is None
    assert link.latest(130.0, 0.25) is None
    # It resumes: a lost-target report is fresh news too, for the controller to act on (stop servoing).
    clock.t = 131.0
    emu.send((), status=Status.NO_PARTICLE)
    arrived(link, "frames", 3)
    frame = link.latest(131.0, 0.1)
    assert frame.seq == 2 and not frame.ok and frame.points == ()
    assert frame.capture_us == 31_000_000  # the emulator's counter started with its clock at 100 s
    with pytest.raises(ValueError, match="max_age_s"):
        link.latest(131.0, 0.0)


def test_a_frame_stamped_after_the_callers_now_is_skipped_not_taken_as_fresh(pty_line, links):
    clock = FakeClock(10.0)
    emu, path, _ = pty_line(clock=clock)
    link = links(path, clock=clock)
    emu.send(SQUARE)
    arrived(link, "frames", 1)
    clock.t = 10.2
    emu.send(SQUARE)
    arrived(link, "frames", 2)
    # A caller that read its clock at 10.1 must get the frame of 10.0, as if the second had not arrived.
    assert link.latest(10.1, 0.15).seq == 0
    assert link.latest(10.1, 0.05) is None
    # A clock behind the link's (a wrong clock passed in) sees nothing at all: no false freshness.
    assert link.latest(9.0, 100.0) is None


def test_link_never_serves_corrupt_truncated_or_repeated_frames(pty_line, links):
    clock = FakeClock(0.0)
    emu, path, _ = pty_line(clock=clock)
    link = links(path, clock=clock, image_size=(1024, 768))
    emu.send(SQUARE)  # 0
    arrived(link, "frames", 1)
    emu.corrupt_next()
    emu.send(SQUARE)  # 1: a point's sign and exponent flipped
    arrived(link, "bad_crc", 1)
    assert link.latest(0.0, 1.0).seq == 0
    emu.truncate_next()
    emu.send(SQUARE)  # 2: cut in half; found out when the next one arrives
    emu.inject_garbage(b"\x00\xa5\x5a\x99 line noise \xa5")
    emu.send(SQUARE)  # 3
    arrived(link, "frames", 2)
    c = link.counters()
    assert (c["truncated"], c["bad_kind"], c["dropped"]) == (1, 1, 2)
    assert link.latest(0.0, 1.0).seq == 3
    # A stuck sender repeating its last frame must not keep the link looking alive.
    clock.t = 1.0
    emu.repeat_next()
    emu.send(SQUARE)
    arrived(link, "repeated", 1)
    assert link.latest(1.0, 0.5) is None
    emu.skip_next(3)
    emu.send(SQUARE)  # 7
    arrived(link, "frames", 3)
    assert link.latest(1.0, 0.5).seq == 7 and link.counters()["dropped"] == 5
    assert link.counters()["port_errors"] == 0 and link.last_error == ""


def test_an_unplugged_port_is_reported_goes_stale_and_is_reopened(pty_line, links, tmp_path):
    clock = FakeClock(0.0)
    emu, path, master = pty_line(clock=clock)
    device = tmp_path / "ttyCVS"  # a udev-style name, re-pointed when the adapter comes back
    device.symlink_to(path)
    link = links(str(device), clock=clock, retry_s=0.02)
    emu.send(SQUARE)
    arrived(link, "frames", 1)
    master.close()  # the line is gone
    arrived(link, "port_errors", 1)
    assert link.last_error.startswith(("SerialException", "OSError"))  # pyserial's words vary with the call
    clock.t = 0.5
    assert link.latest(0.5, 0.1) is None
    # Reopen attempts fail while the device is missing; they are not counted as new port failures.
    wait_until(lambda: "could not open port" in link.last_error, IO_TIMEOUT, "a failed reopen attempt")
    emu2, path2, _ = pty_line(clock=clock)  # the unit restarted too: seq 0 again is no repeat
    device.unlink()
    device.symlink_to(path2)
    arrived(link, "reconnects", 1)
    emu2.send(SQUARE[::-1])
    arrived(link, "frames", 2)
    frame = link.latest(0.5, 0.1)
    assert frame.points == SQUARE[::-1] and frame.received_s == 0.5
    c = link.counters()
    assert (c["port_errors"], c["repeated"], c["dropped"], c["seq_resets"]) == (1, 0, 0, 0)


def test_link_arguments_are_checked_and_close_is_prompt(pty_line, tmp_path):
    with pytest.raises(RuntimeError, match="ttyNONE"):
        VisionLink(str(tmp_path / "ttyNONE"), 115200, 0.05)
    _, path, _ = pty_line()
    for baud, timeout, match in ((0, 0.05, "baud"), (True, 0.05, "baud"), (115200, 0.0, "timeout_s"),
                                 (115200, math.inf, "timeout_s")):
        with pytest.raises(ValueError, match=match):
            VisionLink(path, baud, timeout)
    with pytest.raises(ValueError, match="image_size"):
        VisionLink(path, 115200, 0.05, image_size=(1024.0, 768))
    link = VisionLink(path, 115200, 0.05)
    t0 = time.monotonic()
    link.close()
    assert time.monotonic() - t0 < 0.5
    link.close()  # a second close is harmless
