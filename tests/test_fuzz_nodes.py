"""Seeded fuzz of every node that subscribes to anything, each node started alone (issue 7).

This process plays the node's whole world: it publishes hostile messages (tests/fuzz_messages.py:
NaN, infinite and huge floats in every float field, negative, zero, far-past and future stamps, empty
and odd-length arrays, images that disagree with their data, camera_info without a focal length, a
10k-message burst) into every topic the node reads, and watches what it sends. For each node it asserts

* the process lives, and no callback raised (the spin loop's "a callback failed" line: a refusal
  must be the node's own, with its reason);
* nothing it sends because of a hostile input is motion: a driver's command to its backend (the
  sim backend's topics), a controller's command, a goal, is zero or absent;
* afterwards, a good input still gets its good answer (waited for with a deadline).

Each test starts its node once and feeds it all its cases. ``VS_FUZZ_SEED`` replays a run; the inputs
tried per node and case are printed (``-s``) and recorded as the test's ``fuzz_inputs`` property.
"""
from __future__ import annotations

import math
import random
import re
import subprocess
import time
from collections import Counter
from typing import Callable, Iterable, Iterator

import numpy as np
import pytest

import fuzz_messages as fm
from graph_helpers import OutputWatcher, spin_until, vs_command

NS = "/fuzz"
BURST = 10_000
S = 1_000_000_000


def _finite_zero(values: Iterable[float]) -> bool:
    return all(v == 0.0 for v in values)


def _stamp_key(msg) -> tuple[int, int]:
    return int(msg.header.stamp.sec), int(msg.header.stamp.nanosec)


class Fuzz:
    """The node under test as a process, and this process's node that feeds it and listens to it."""

    def __init__(self, start_node, package: str, executable: str, params: Iterable[str] = ()) -> None:
        from vs_runtime.ros import Node, init

        args = ["run", package, executable, "--ros-args", "-r", f"__ns:={NS}", "-p", "use_sim_time:=false"]
        for p in params:
            args += ["-p", p]
        # the scene or law under test, where one executable is fuzzed in several
        self.name = " ".join([executable, *(p for p in params if p.startswith(("scene:=", "control.law:=")))])
        self.env = start_node.env
        self.proc = subprocess.Popen(vs_command(*args), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     env=self.env)
        start_node.procs.append(self.proc)
        self.watch = OutputWatcher(self.proc)
        init(args=[])
        self.node = Node(f"fuzz_{executable}")
        self.seed = fm.seed()
        self.rng = random.Random(f"{self.seed}/{executable}")
        self.tried: Counter = Counter()
        self.unanswered: Counter = Counter()
        self.current = ("good", "")  # the input in flight: what an output arriving now answers
        self.outputs: dict[str, list[tuple[object, tuple[str, str]]]] = {}
        self.streams: list[Callable[[], None]] = []  # good context the world keeps sending (encoders, ...)
        self._pubs: list = []
        self._subs: list = []

    # -- wiring ---------------------------------------------------------------------------------
    def publisher(self, msg_type, topic: str, qos=10):
        pub = self.node.create_publisher(msg_type, f"{NS}/{topic}" if not topic.startswith("/") else topic, qos)
        self._pubs.append(pub)
        return pub

    def listen(self, msg_type, topic: str, qos=10) -> list:
        """Keep every message the node sends on ``topic``, with the input in flight when it came."""
        out = self.outputs.setdefault(topic, [])
        self._subs.append(self.node.create_subscription(
            msg_type, f"{NS}/{topic}" if not topic.startswith("/") else topic,
            lambda m: out.append((m, self.current)), qos))
        return out

    def stream(self, action: Callable[[], None], period: float) -> None:
        due = [0.0]

        def run() -> None:
            if time.monotonic() >= due[0]:
                action()
                due[0] = time.monotonic() + period

        self.streams.append(run)

    def _every(self) -> None:
        for run in self.streams:
            run()

    def connected(self, publishes: Iterable = None, hears: Iterable = None, timeout: float = 40.0) -> None:
        """Wait until the node reads every topic this process writes and writes the ones it listens to."""
        pubs = list(self._pubs if publishes is None else publishes)
        subs = list(self._subs if hears is None else hears)
        def seen() -> bool:
            assert self.proc.poll() is None, f"{self.name} did not start:\n{self.watch.text()[-3000:]}"
            return (all(p.get_subscription_count() > 0 for p in pubs)
                    and all(s.get_publisher_count() > 0 for s in subs))

        self.spin_until(seen, timeout, f"{self.name} and the fuzzer see each other")

    def spin_until(self, predicate, timeout: float, what: str) -> float:
        return spin_until(self.node, predicate, timeout, what, every=self._every, period=0.002,
                          context=lambda: self.watch.text()[-3000:])

    def now(self):
        return self.node.get_clock().now()

    def stamp(self, ahead_s: float = 0.0):
        from vs_runtime.ros import Duration

        return (self.now() + Duration(nanoseconds=int(ahead_s * S))).to_msg()

    # -- feeding --------------------------------------------------------------------------------
    def send(self, pub, hostile: fm.Hostile, answered: Callable[[object], Callable[[], bool]] | None = None,
             timeout: float = 1.0) -> None:
        """Publish one hostile input; wait for its answer if the node answers every input (else pace)."""
        from vs_runtime.ros import spin_once

        case, what, msg = hostile
        self.current = (case, what)
        ready = answered(msg) if answered is not None else None
        pub.publish(msg)
        self.tried[case] += 1
        if ready is None:
            self._every()
            spin_once(self.node, timeout_sec=0.003)
        else:
            try:
                self.spin_until(ready, timeout, f"an answer to {what}")
            except AssertionError:
                self.unanswered[case] += 1
        if self.proc.poll() is not None:
            raise AssertionError(f"{self.name} died on {case}: {what}\n{self.watch.text()[-3000:]}")

    def send_all(self, pub, hostiles: Iterable[fm.Hostile], answered=None, timeout: float = 1.0) -> list:
        sent = []
        for hostile in hostiles:
            self.send(pub, hostile, answered, timeout)
            sent.append(hostile[2])
        return sent

    def burst(self, pub, messages: list, count: int = BURST) -> None:
        """``count`` messages as fast as the publisher takes them, cycling through ``messages``."""
        from vs_runtime.ros import spin_once

        self.current = ("burst", f"{count} messages")
        for i, msg in enumerate(fm.burst(messages, count)):
            pub.publish(msg)
            if i % 500 == 0:
                self._every()
                spin_once(self.node, timeout_sec=0.0)
        self.tried["burst"] += count

    def good(self, pub, msg, answer: Callable[[], object | None], what: str, timeout: float = 10.0,
             resend: float = 0.5):
        """Publish a good input until ``answer()`` gives its answer (not None); returns that answer."""
        self.current = ("good", what)
        found: list = []
        sent = [0.0]

        def again() -> None:
            if time.monotonic() - sent[0] > resend:  # the first samples after a match may be missed
                pub.publish(msg)
                sent[0] = time.monotonic()

        def done() -> bool:
            again()
            value = answer()
            if value is not None:
                found.append(value)
            return bool(found)

        self.spin_until(done, timeout, f"{self.name} answers the good {what}")
        return found[0]

    def good_fresh(self, pub, make: Callable[[], object], answer_for: Callable[[object], Callable[[], object | None]],
                   what: str, timeout: float = 10.0, resend: float = 0.5):
        """:meth:`good` for a node that refuses input older than its age limit: each resend is a fresh message
        from ``make()`` (a first one that a loaded start delays past the limit would stay stale however often
        it came again); returns the answer to any of them, ``answer_for(msg)()``."""
        self.current = ("good", what)
        answers: list = []
        found: list = []
        sent = [0.0]

        def done() -> bool:
            if time.monotonic() - sent[0] > resend:
                msg = make()
                answers.append(answer_for(msg))
                pub.publish(msg)
                sent[0] = time.monotonic()
            found.extend(v for v in (a() for a in answers) if v is not None)
            return bool(found)

        self.spin_until(done, timeout, f"{self.name} answers the good {what}")
        return found[0]

    # -- verdicts -------------------------------------------------------------------------------
    def motions(self, topic: str, is_motion: Callable[[object], bool], start: int = 0, end: int | None = None) -> list:
        """(case, what) of every output on ``topic`` in [start, end) that is motion, as received."""
        return [(cur, m) for m, cur in self.outputs[topic][start:end] if cur[0] != "good" and is_motion(m)]

    def alive(self) -> None:
        text = self.watch.text()
        assert self.proc.poll() is None, f"{self.name} died\n{text[-3000:]}"
        assert "Traceback" not in text, text[-3000:]
        assert "a callback failed" not in text, f"a callback of {self.name} raised on its input:\n{text[-3000:]}"

    def report(self, record_property) -> None:
        table = {case: self.tried[case] for case in sorted(self.tried)}
        line = ", ".join(f"{case} {n}" for case, n in table.items())
        extra = f"; unanswered {dict(self.unanswered)}" if self.unanswered else ""
        print(f"\nfuzz {self.name} (seed {self.seed}): {line}; total {sum(table.values())}{extra}")
        record_property("fuzz_inputs", table)
        record_property("fuzz_seed", self.seed)

    def close(self) -> None:
        self.node.destroy_node()


@pytest.fixture
def fuzz(start_node, record_property):
    """fuzz(package, executable, *params) -> Fuzz; reports and cleans up after the test."""
    from vs_runtime.ros import try_shutdown

    made: list[Fuzz] = []

    def make(package: str, executable: str, *params: str) -> Fuzz:
        made.append(Fuzz(start_node, package, executable, params))
        return made[-1]

    yield make
    for f in made:
        f.report(record_property)
        f.close()
    try_shutdown()


def _answer_by(outputs: list, key: Callable[[object], object], value: object):
    """A predicate factory: an output with ``key(output) == value`` arrived after the call."""
    start = len(outputs)
    return lambda: any(key(m) == value for m, _ in outputs[start:])


def _first_after(outputs: list, start: int, key, value):
    for m, _ in outputs[start:]:
        if key(m) == value:
            return m
    return None


# --------------------------------------------------------------------------- MARCO camera-side nodes

CAMERA = dict(width=640, height=480, fx=579.41, fy=579.41, cx=319.5, cy=239.5)
# s*: what the servo nodes work out for this camera with their defaults, target.side 0.2 m seen from Z* = 1 m
# (vs_control.feature_servo.centred_square)
DESIRED = np.array([CAMERA["cx"], CAMERA["cy"]]) + 0.1 * CAMERA["fx"] * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])
SEEN = DESIRED + [[12.0, -7.0], [9.0, -5.0], [14.0, -3.0], [8.0, -9.0]]  # off the goal: a command that moves


def _camera_info():
    from vs_common.camera_model import PinholeCamera, camera_info_msg

    return camera_info_msg(PinholeCamera(**CAMERA))


def _polygon(points: np.ndarray, stamp, frame_id: str = ""):
    from vs_runtime.interfaces import Point32, Polygon, PolygonStamped

    msg = PolygonStamped(polygon=Polygon(points=[Point32(x=float(u), y=float(v), z=0.0) for u, v in points]))
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    return msg


def _twist_values(msg) -> list[float]:
    t = msg.twist
    return [t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z]


def _feature_cases(f: Fuzz, good) -> Iterable[fm.Hostile]:
    yield from fm.bad_floats(good, f.rng, skip=lambda p: p[-1] == "z")  # z of a pixel is not read
    yield from fm.with_stamps(good, lambda: f.now().nanoseconds)
    yield from fm.polygons(good, f.rng)


def _servo_node_under_fuzz(f: Fuzz, command_topics: dict[str, Callable[[object], list[float]]],
                           joint_states=None) -> None:
    """ibvs and marco_kinematics: camera_info + features (+ joint_states) -> commands stamped like the features.

    Every features message is answered; the answer to a hostile one, or to a good one without a valid
    camera_info (or joint state), must be the null command; with valid context, the answer to the good
    features is the same before and after every hostile camera_info and the burst.
    """
    from vs_runtime.interfaces import CameraInfo, JointState, PolygonStamped, TwistStamped

    info_pub = f.publisher(CameraInfo, "camera/camera_info")
    feat_pub = f.publisher(PolygonStamped, "features")
    js_pub = f.publisher(JointState, "joint_states") if joint_states else None
    for topic in command_topics:
        f.listen(JointState if topic == "pan_tilt/cmd" else TwistStamped, topic)
    first = next(iter(command_topics))
    out = f.outputs[first]
    f.connected(hears=f._subs)

    def good_features():
        return _polygon(SEEN, f.stamp())

    def values(m) -> list[float]:
        return [v for topic, get in command_topics.items() for v in get(m[topic])]

    def answers_to(msg) -> dict | None:
        key = _stamp_key(msg)
        found = {t: _first_after(f.outputs[t], 0, _stamp_key, key) for t in command_topics}
        return found if all(v is not None for v in found.values()) else None

    def ask(msg, what: str) -> list[float]:
        """The node's command answering the features ``msg`` (waited for)."""
        return values(f.good(feat_pub, msg, lambda: answers_to(msg), what))

    def is_motion(m) -> bool:
        return not _finite_zero(command_topics[first](m))

    # 1. context that is never valid: the answer to good features must be the null command
    if joint_states:
        info_pub.publish(_camera_info())
        # the node reads the positions of pan and tilt only
        for case in list(fm.bad_floats(joint_states, f.rng, skip=lambda p: p[0] != "position")) \
                + list(fm.joint_states(joint_states, f.rng)):
            f.send(js_pub, case)
            msg = good_features()
            assert _finite_zero(ask(msg, f"features after the joint state {case[1]}")), \
                f"{f.name} moved on the joint state {case[1]}"
        f.stream(lambda: js_pub.publish(joint_states()), 0.05)
    else:
        for case in fm.camera_infos(_camera_info, f.rng, odd_but_valid=False):
            f.send(info_pub, case)
            assert _finite_zero(ask(good_features(), f"features after the camera_info {case[1]}")), \
                f"{f.name} moved on the camera_info {case[1]}"
    # 2. valid context: the reference command
    info_pub.publish(_camera_info())
    f.spin_until(lambda: not _finite_zero(ask(good_features(), "features with camera_info")), 10.0,
                 "a moving command for good features")
    reference = ask(good_features(), "reference features")
    assert all(math.isfinite(v) for v in reference) and not _finite_zero(reference)

    # 3. hostile features: each answered with the null command
    start = len(out)
    f.send_all(feat_pub, _feature_cases(f, good_features),
               answered=lambda m: _answer_by(out, _stamp_key, _stamp_key(m)))
    assert ask(good_features(), "features after the hostile ones") == pytest.approx(reference)
    assert f.motions(first, is_motion, start) == []

    # 4. hostile camera_info after a valid one: the node keeps the valid one (or refuses to command)
    for case in fm.camera_infos(_camera_info, f.rng):
        f.send(info_pub, case)
        answer = ask(good_features(), f"features after the camera_info {case[1]}")
        assert _finite_zero(answer) or answer == pytest.approx(reference), \
            f"{f.name} commanded {answer} after the camera_info {case[1]} (valid camera: {reference})"

    # 5. the burst: hostile features of every kind, as fast as they go; the good features after it may
    # wait behind the burst until they are stale (and get the null command): fresh ones are sent until
    # the node has caught up
    start = len(out)
    f.burst(feat_pub, list(m for _, _, m in _feature_cases(f, good_features)))
    after: list = []
    f.spin_until(lambda: not _finite_zero(after.append(ask(good_features(), "features after the burst"))
                                          or after[-1]), 20.0, "a moving command after the burst")
    assert after[-1] == pytest.approx(reference)
    assert f.motions(first, is_motion, start) == []
    f.alive()


def test_ibvs_under_fuzz(fuzz):
    f = fuzz("vs_control", "ibvs")
    _servo_node_under_fuzz(f, {"camera_twist": _twist_values})


def test_marco_kinematics_under_fuzz(fuzz):
    from vs_runtime.interfaces import JointState

    # accelerations beyond any step: every answer is then the law's, comparable with one reference, not a
    # step of the ramp from the last null command (test_marco_kinematics_ramps_from_rest_and_stops_at_once)
    f = fuzz("vs_control", "marco_kinematics", "limits.v_accel_max:=1e9", "limits.w_accel_max:=1e9")

    def joint_states():
        msg = JointState(name=["pan", "tilt"], position=[0.1, -0.05], velocity=[0.0, 0.0], effort=[])
        msg.header.stamp = f.stamp()
        return msg

    _servo_node_under_fuzz(f, {"cmd_vel": lambda m: [m.twist.linear.x, m.twist.angular.z],
                               "pan_tilt/cmd": lambda m: list(m.velocity)}, joint_states)


def test_marco_kinematics_two_stage_under_fuzz(fuzz):
    """control.law two_stage: a hostile camera_twist (values or stamp) gets the null command; a good one its answer."""
    from vs_runtime.interfaces import JointState, TwistStamped

    f = fuzz("vs_control", "marco_kinematics", "control.law:=two_stage", "limits.v_accel_max:=1e9",
             "limits.w_accel_max:=1e9")  # no ramp: every answer is the law's (see test_marco_kinematics_under_fuzz)
    twist_pub, js_pub = f.publisher(TwistStamped, "camera_twist"), f.publisher(JointState, "joint_states")
    base, head = f.listen(TwistStamped, "cmd_vel"), f.listen(JointState, "pan_tilt/cmd")
    f.connected(hears=f._subs)

    def joint_states():
        msg = JointState(name=["pan", "tilt"], position=[0.1, -0.05], velocity=[0.0, 0.0], effort=[])
        msg.header.stamp = f.stamp()
        return msg

    def good_twist():
        msg = TwistStamped()
        msg.header.stamp, msg.header.frame_id = f.stamp(), "camera_optical_frame"
        t = msg.twist  # what the IBVS law asks at a few tens of pixels of error: forward, left, a little turn
        t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z = 0.02, -0.01, 0.08, 0.01, -0.03, 0.02
        return msg

    def ask(what: str) -> list[float]:
        msg = good_twist()
        key = _stamp_key(msg)
        got = lambda: (lambda b, h: None if b is None or h is None else [b.twist.linear.x, b.twist.angular.z,
                                                                         *h.velocity])(
            _first_after(base, 0, _stamp_key, key), _first_after(head, 0, _stamp_key, key))
        return f.good(twist_pub, msg, got, what)

    f.stream(lambda: js_pub.publish(joint_states()), 0.05)
    f.spin_until(lambda: not _finite_zero(ask("twist with joint states")), 10.0, "a moving command")
    reference = ask("reference twist")
    start = {topic: len(f.outputs[topic]) for topic in ("cmd_vel", "pan_tilt/cmd")}
    cases = list(fm.bad_floats(good_twist, f.rng)) + list(fm.with_stamps(good_twist, lambda: f.now().nanoseconds))
    f.send_all(twist_pub, cases, answered=lambda m: _answer_by(base, _stamp_key, _stamp_key(m)))
    f.burst(twist_pub, [m for _, _, m in cases])
    after: list = []
    f.spin_until(lambda: not _finite_zero(after.append(ask("twist after the hostile ones")) or after[-1]), 20.0,
                 "a moving command after the burst")
    assert after[-1] == pytest.approx(reference)
    moved = f.motions("cmd_vel", lambda m: not _finite_zero([m.twist.linear.x, m.twist.angular.z]), start["cmd_vel"]) \
        + f.motions("pan_tilt/cmd", lambda m: not _finite_zero(m.velocity), start["pan_tilt/cmd"])
    assert moved == [], f"{len(moved)} moving commands on hostile twists; first: {moved[0]}"
    assert f.unanswered["float"] == 0 and f.unanswered["stamp"] == 0, f.unanswered
    f.alive()


def test_marco_kinematics_ramps_from_rest_and_stops_at_once(fuzz):
    """The base ramps up within its accelerations and the head keeps in step; a null command is at once.

    The same features, again and again, ask for one command q*: each answer must be a q* of a share that
    grows from 0 (the first frame from rest) to 1, the same share for the head as for the base; an invalid
    frame gets the null command at once, and the next good one starts the ramp again.
    """
    from vs_runtime.interfaces import CameraInfo, JointState, Odometry, PolygonStamped, TwistStamped

    f = fuzz("vs_control", "marco_kinematics")
    info_pub = f.publisher(CameraInfo, "camera/camera_info")
    feat_pub = f.publisher(PolygonStamped, "features")
    js_pub = f.publisher(JointState, "joint_states")
    base, head = f.listen(TwistStamped, "cmd_vel"), f.listen(JointState, "pan_tilt/cmd")
    f.connected(hears=f._subs)
    info_pub.publish(_camera_info())

    def joint_states():
        msg = JointState(name=["pan", "tilt"], position=[0.1, -0.05], velocity=[0.0, 0.0], effort=[])
        msg.header.stamp = f.stamp()
        return msg

    f.stream(lambda: js_pub.publish(joint_states()), 0.05)

    def answer(points) -> np.ndarray:
        """(v, w, pan rate, tilt rate) answering features at ``points``, stamped now."""
        msg = _polygon(points, f.stamp())
        key = _stamp_key(msg)
        got = lambda: (lambda b, h: None if b is None or h is None else
                       np.array([b.twist.linear.x, b.twist.angular.z, *h.velocity]))(
            _first_after(base, 0, _stamp_key, key), _first_after(head, 0, _stamp_key, key))
        return f.good(feat_pub, msg, got, "features", resend=10.0)

    def ramp(points) -> list[np.ndarray]:
        """Answers to the same features until they stop changing: the ramp to q*. The ramp is paced by the
        node's clock, so the frames it takes depend on how fast they come (500 took 1 s here): the bound is
        wall time, far beyond the second or two that the accelerations need."""
        answers, end = [answer(points)], time.monotonic() + 30.0
        while len(answers) < 3 or not np.allclose(answers[-1], answers[-2], rtol=1e-9, atol=1e-12):
            assert time.monotonic() < end, f"no steady command after 30 s, {len(answers)} frames: {answers[-3:]}"
            answers.append(answer(points))
        return answers

    from vs_control.marco_kinematics import MarcoParams
    from vs_control.marco_kinematics_node import REST_AFTER

    # a step from rest is at most the base's accelerations times the longest gap taken as a step
    # (REST_AFTER), however long the node took between two frames: the target far off asks more than that
    step = np.array([MarcoParams.v_accel_max, MarcoParams.w_accel_max]) * REST_AFTER
    far = DESIRED.mean(axis=0) + 0.6 * (DESIRED - DESIRED.mean(axis=0))  # the target far off: drive ahead
    # camera_info and joint states are in once a frame gets a moving answer; an invalid frame then stops it
    f.spin_until(lambda: not _finite_zero(list(answer(far))), 10.0, "a moving command")
    assert _finite_zero(list(answer(far[:3])))
    first = ramp(far)
    q_star = first[-1]
    assert np.all(np.abs(q_star) > 1e-6), f"every joint moves for these features: {q_star}"
    # the largest share of q* one step from rest can give: below 1, or q* would tell nothing
    one_step = min(float(step[j] / abs(q_star[j])) for j in (0, 1))
    assert one_step < 1.0, f"q* {q_star} is within one step: it would tell nothing"
    for attempt in range(2):
        shares = [float(a @ q_star / (q_star @ q_star)) for a in first]
        for a, share in zip(first, shares):
            assert a == pytest.approx(share * q_star, rel=1e-6, abs=1e-9), "the head is out of step with the base"
        assert all(0.0 <= s1 <= s2 + 1e-9 for s1, s2 in zip(shares, shares[1:])), f"not a ramp up: {shares}"
        assert shares[0] <= one_step + 1e-9, f"no ramp from rest: shares {shares[:5]}, one step {one_step:.3f}"
        # an invalid frame (3 points): the null command at once, then the ramp starts again from rest
        assert _finite_zero(list(answer(far[:3])))
        first = ramp(far)
        assert first[-1] == pytest.approx(q_star, rel=1e-6)
    # odometry of a base held still (a driver holding it at start): each command is one step from rest,
    # however many frames ask for more, where from the last command alone they reached q*
    odom_pub = f.publisher(Odometry, "odom")
    f.stream(lambda: odom_pub.publish(Odometry()), 0.02)
    f.spin_until(lambda: odom_pub.get_subscription_count() > 0, 5.0, "the node reads odom")
    assert _finite_zero(list(answer(far[:3])))
    held = [answer(far) for _ in range(30)]
    # the first of them may come before the first odom sample
    assert all(np.all(np.abs(a[:2]) <= step + 1e-9) for a in held[10:]), \
        f"the command ran ahead of a base held still: {held[10:]}"
    f.alive()


def test_marco_kinematics_odom_under_fuzz(fuzz):
    """Hostile odometry (the ramp's measured base speed) never gives a command beyond the velocity limits nor a
    non-finite one; good features after it still move the robot."""
    from vs_control.marco_kinematics import MarcoParams
    from vs_runtime.interfaces import CameraInfo, JointState, Odometry, PolygonStamped, TwistStamped

    f = fuzz("vs_control", "marco_kinematics")  # default accelerations: the ramp from odom is what is fuzzed
    info_pub = f.publisher(CameraInfo, "camera/camera_info")
    feat_pub = f.publisher(PolygonStamped, "features")
    js_pub, odom_pub = f.publisher(JointState, "joint_states"), f.publisher(Odometry, "odom")
    base, head = f.listen(TwistStamped, "cmd_vel"), f.listen(JointState, "pan_tilt/cmd")
    f.connected(hears=f._subs)
    info_pub.publish(_camera_info())

    def joint_states():  # rates too: the ramp starts from measured rates only with both odom and head rates
        msg = JointState(name=["pan", "tilt"], position=[0.1, -0.05], velocity=[0.0, 0.0], effort=[])
        msg.header.stamp = f.stamp()
        return msg

    def odom():
        msg = Odometry()
        msg.header.stamp, msg.header.frame_id, msg.child_frame_id = f.stamp(), "odom", "base_link"
        msg.pose.pose.orientation.w = 1.0
        msg.twist.twist.linear.x, msg.twist.twist.angular.z = 0.05, -0.02  # a base under way
        return msg

    f.stream(lambda: js_pub.publish(joint_states()), 0.05)

    def answer(what: str) -> np.ndarray:
        msg = _polygon(SEEN, f.stamp())
        key = _stamp_key(msg)
        got = lambda: (lambda b, h: None if b is None or h is None else
                       np.array([b.twist.linear.x, b.twist.angular.z, *h.velocity]))(
            _first_after(base, 0, _stamp_key, key), _first_after(head, 0, _stamp_key, key))
        return f.good(feat_pub, msg, got, what)

    odom_pub.publish(odom())
    f.spin_until(lambda: not _finite_zero(list(answer("features with odom"))), 10.0, "a moving command")
    limits = MarcoParams().velocity_limits
    cases = list(fm.bad_floats(odom, f.rng, skip=lambda p: "covariance" in p)) \
        + list(fm.with_stamps(odom, lambda: f.now().nanoseconds))
    for case in cases:  # each hostile odom is the latest measurement when the next features come
        f.send(odom_pub, case)
        answer(f"features after the odom {case[1]}")
    f.burst(odom_pub, [m for _, _, m in cases], BURST // 2)
    answer("features after the odom burst")
    commands = [(cur, [m.twist.linear.x, m.twist.angular.z]) for m, cur in base] \
        + [(cur, [0.0, 0.0, *m.velocity]) for m, cur in head]
    beyond = [(cur, q) for cur, q in commands
              if not (np.all(np.isfinite(q)) and np.all(np.abs(q) <= limits[:len(q)] + 1e-12))]
    assert beyond == [], f"{len(beyond)} commands not finite or beyond the limits {limits}; first: {beyond[0]}"
    f.stream(lambda: odom_pub.publish(odom()), 0.02)
    f.spin_until(lambda: not _finite_zero(list(answer("features after the hostile odom"))), 10.0,
                 "a moving command after the hostile odom")
    f.alive()


def _pattern_image(stamp, size=(320, 240)):
    import cv2
    from vs_common.image import numpy_to_image

    w, h = size
    image = np.full((h, w), 255, np.uint8)
    for x, y in ((w // 2 - 50, h // 2 - 50), (w // 2 + 50, h // 2 - 50), (w // 2 + 50, h // 2 + 50),
                 (w // 2 - 50, h // 2 + 50)):
        cv2.circle(image, (x, y), 14, 0, -1)
    msg = numpy_to_image(image, "mono8")
    msg.header.stamp = stamp
    return msg


def test_blob_detector_under_fuzz(fuzz):
    """Every image is answered on features (the node's promise), with no points for a hostile one."""
    from vs_runtime.interfaces import Image, PolygonStamped

    f = fuzz("vs_perception", "blob_detector")
    pub = f.publisher(Image, "camera/image_raw")
    out = f.listen(PolygonStamped, "features")
    f.connected()
    serial = iter(range(1, 10 ** 9))

    def tagged(msg):
        msg.header.frame_id = f"fz{next(serial)}"  # answers carry the image's header: frame_id finds them
        return msg

    def good():
        return tagged(_pattern_image(f.stamp()))

    def points_of(msg):
        return lambda: (lambda m: None if m is None else len(m.polygon.points))(
            _first_after(out, 0, lambda o: o.header.frame_id, msg.header.frame_id))

    msg = good()
    assert f.good(pub, msg, points_of(msg), "pattern") == 4
    cases = [(c, w, tagged(m)) for c, w, m in list(fm.images(good, f.rng))
             + list(fm.with_stamps(good, lambda: f.now().nanoseconds))]
    start = len(out)
    f.send_all(pub, cases, answered=lambda m: _answer_by(out, lambda o: o.header.frame_id, m.header.frame_id))
    # features from an image that cannot be read are invented; a good image under a bad stamp is still an image,
    # and so is 8-bit data flagged big-endian (a byte has no order)
    invented = [(cur, len(m.polygon.points)) for m, cur in out[start:] if cur[0] == "image" and m.polygon.points
                and cur[1] != "big-endian flag on 8-bit data"]
    assert invented == [], invented
    assert f.unanswered["image"] == 0 and f.unanswered["stamp"] == 0, f.unanswered
    small = [m for _, _, m in fm.images(lambda: tagged(_pattern_image(f.stamp(), (16, 12))), f.rng)]
    f.burst(pub, small)
    msg = good()
    assert f.good(pub, msg, points_of(msg), "pattern after the burst") == 4
    f.alive()


# --------------------------------------------------------------------------- the recorder


def test_recorder_under_fuzz(fuzz, tmp_path):
    """vs record takes hostile messages (and, on rclpy, bytes that are no message) as any others, and a burst;
    the good messages after them are in the bag, which rosbags and vs bag info read whole."""
    from rosbags.rosbag2 import Reader
    from test_record_play import _flushed
    from vs_runtime.backend import use_rclpy
    from vs_runtime.interfaces import CameraInfo, Image, JointState, PolygonStamped, typestore

    bag = tmp_path / "bag"
    topics = {"features": PolygonStamped, "camera/image_raw": Image, "camera/camera_info": CameraInfo,
              "joint_states": JointState}
    f = fuzz("vs_tools", "recorder", f"output:={bag}", f"topics:=[{', '.join(topics)}]", "flush_period:=0.05",
             "fsync:=false")
    pubs = {topic: f.publisher(ty, topic) for topic, ty in topics.items()}
    f.connected(hears=[])

    def joint_states():
        msg = JointState(name=["pan", "tilt"], position=[0.1, -0.05], velocity=[0.0, 0.0], effort=[])
        msg.header.stamp = f.stamp()
        return msg

    goods = {"features": lambda: _polygon(SEEN, f.stamp()),
             "camera/image_raw": lambda: _pattern_image(f.stamp(), (32, 24)),  # small: the burst writes 2500
             "camera/camera_info": _camera_info, "joint_states": joint_states}
    now = lambda: f.now().nanoseconds
    cases = {"features": list(_feature_cases(f, goods["features"])),
             "camera/image_raw": list(fm.images(goods["camera/image_raw"], f.rng))
             + list(fm.with_stamps(goods["camera/image_raw"], now)),
             "camera/camera_info": list(fm.camera_infos(_camera_info, f.rng)),
             "joint_states": list(fm.bad_floats(joint_states, f.rng)) + list(fm.joint_states(joint_states, f.rng))
             + list(fm.with_stamps(joint_states, now))}
    if use_rclpy():  # the embedded runtime's publisher refuses bytes that are no message (rclpy sends them)
        cases["features"] += list(fm.malformed_cdr(f.rng))
    for topic, hostile in cases.items():
        f.send_all(pubs[topic], hostile)
    for topic, hostile in cases.items():
        f.burst(pubs[topic], [m for _, _, m in hostile], BURST // len(cases))
    f.alive()
    # a good message on each topic, again, until each grows the topic's count in the bag by exactly one, twice
    # in a row: the recorder has then taken every message before it (reliable delivery keeps a writer's order)
    serial = iter(range(10 ** 9))
    recorded = [f"{NS}/{t}" for t in topics]
    in_a_row = [0]

    def caught_up() -> bool:
        before = _flushed(bag)
        for topic, pub in pubs.items():
            msg = goods[topic]()
            msg.header.frame_id = f"good {next(serial)}"
            pub.publish(msg)
        f.spin_until(lambda: all(_flushed(bag).get(t, 0) > before.get(t, 0) for t in recorded), 10.0,
                     "the recorder flushes the good messages")
        after = _flushed(bag)
        in_a_row[0] = in_a_row[0] + 1 if all(after[t] == before.get(t, 0) + 1 for t in recorded) else 0
        return in_a_row[0] >= 2

    f.current = ("good", "messages after the hostile ones")
    f.spin_until(caught_up, 60.0, "the recorder takes each good message as it comes")
    f.proc.send_signal(subprocess.signal.SIGINT)
    assert f.proc.wait(timeout=20) == 0, f.watch.text()[-3000:]
    assert "Traceback" not in f.watch.text() and "a callback failed" not in f.watch.text(), f.watch.text()[-3000:]
    counts: Counter = Counter()
    last: dict = {}
    with Reader(bag) as reader:
        for conn, _, data in reader.messages():
            counts[conn.topic] += 1
            last[conn.topic] = (conn.msgtype, bytes(data))
    assert set(counts) == set(recorded), counts
    for topic, (msgtype, data) in last.items():
        assert typestore().deserialize_cdr(data, msgtype).header.frame_id.startswith("good "), topic
    info = subprocess.run(vs_command("bag", "info", str(bag)), capture_output=True, text=True, env=f.env)
    assert info.returncode == 0, info.stdout + info.stderr
    for topic, n in counts.items():
        assert any(f"Topic: {topic} | " in line and f"| Count: {n} |" in line for line in info.stdout.splitlines()), \
            info.stdout


# --------------------------------------------------------------------------- P4P (I.Ca.Ro.)


def test_p4p_pose_under_fuzz(fuzz):
    """No pose from hostile features or without a valid camera_info; a good view still gives its pose."""
    from vs_common.camera_model import PinholeCamera, camera_info_msg
    from vs_common.transforms import make_transform, transform_points
    from vs_perception.pose import circle_points
    from scipy.spatial.transform import Rotation
    from vs_runtime.interfaces import CameraInfo, PolygonStamped, PoseStamped

    camera = PinholeCamera(1024, 768, 3441.0, 3441.0, 511.5, 383.5)
    T = make_transform(Rotation.from_euler("xyz", [15.0, -10.0, 25.0], degrees=True), [-0.01, -0.012, 0.3])
    pixels = camera.project(transform_points(T, circle_points(0.03)))
    f = fuzz("vs_perception", "p4p_pose")
    info_pub = f.publisher(CameraInfo, "camera/camera_info")
    feat_pub = f.publisher(PolygonStamped, "features")
    out = f.listen(PoseStamped, "target/pose")
    f.connected()
    serial = iter(range(1, 10 ** 9))

    def good():
        return _polygon(pixels, f.stamp(), f"fz{next(serial)}")

    def pose_for(msg):
        return lambda: _first_after(out, 0, lambda o: o.header.frame_id, msg.header.frame_id)

    for case in fm.camera_infos(lambda: camera_info_msg(camera), f.rng, odd_but_valid=False):
        f.send(info_pub, case)
        f.send(feat_pub, ("camera_info", f"features after {case[1]}", good()))
    info_pub.publish(camera_info_msg(camera))
    msg = good()
    f.good(feat_pub, msg, pose_for(msg), "features with camera_info")
    start = len(out)
    cases = list(_feature_cases(f, good))
    case_of = {m.header.frame_id: (c, w) for c, w, m in cases}
    f.send_all(feat_pub, cases)
    f.burst(feat_pub, [m for _, _, m in cases])
    for case in fm.camera_infos(lambda: camera_info_msg(camera), f.rng):
        f.send(info_pub, case)
    msg = good()
    pose = f.good(feat_pub, msg, pose_for(msg), "features after the hostile ones")
    assert pose.pose.position.z == pytest.approx(T[2, 3], abs=1e-6)
    # a pose for features that fix none (a stamp is not the pose's business: the features under it are good)
    answered = [(case_of[m.header.frame_id], m.pose) for m, _ in out[start:] if m.header.frame_id in case_of]
    assert [(case, pose) for case, pose in answered if case[0] != "stamp"] == []
    f.alive()


# --------------------------------------------------------------------------- NXC-100


@pytest.fixture(scope="module")
def stereo_views():
    """test_stereo's calibrated rig and its raw views of the ball (rendered once)."""
    from test_stereo import D_LEFT, D_RIGHT, K_LEFT, K_RIGHT, R_RIG, RIG, STEREO_SCENE, T_RIG, render_view

    return RIG, (render_view(K_LEFT, D_LEFT, np.eye(3), np.zeros(3), STEREO_SCENE),
                 render_view(K_RIGHT, D_RIGHT, R_RIG, T_RIG, STEREO_SCENE))


def test_stereo_detector_under_fuzz(fuzz, stereo_views, tmp_path):
    """Hostile left, right or both images of a pair, hostile stamps, a burst; then a good pair gives its point."""
    import cv2
    from vs_common.image import numpy_to_image
    from vs_runtime.interfaces import Image, PointStamped
    from vs_runtime.ros import QoSProfile

    rig, (left_bgr, right_bgr) = stereo_views
    paths = {name: str(tmp_path / f"{name}.yaml") for name in ("left", "right", "extrinsics")}
    rig.to_yaml(paths["left"], paths["right"], paths["extrinsics"])
    f = fuzz("vs_perception", "stereo_detector", *(f"calibration.{k}:={v}" for k, v in paths.items()))
    left_pub = f.publisher(Image, "left/image_raw", QoSProfile(depth=5))
    right_pub = f.publisher(Image, "right/image_raw", QoSProfile(depth=5))
    out = f.listen(PointStamped, "target/point")
    f.connected(timeout=60.0)
    views = [cv2.cvtColor(v, cv2.COLOR_BGR2RGB) for v in (left_bgr, right_bgr)]

    def image(side: int, stamp):
        msg = numpy_to_image(views[side], "rgb8")
        msg.header.stamp = stamp
        return msg

    def good_pair_answered(what: str):
        stamp = f.stamp()
        key = (stamp.sec, stamp.nanosec)

        def answer():
            left_pub.publish(image(0, stamp))
            right_pub.publish(image(1, stamp))
            return _first_after(out, 0, _stamp_key, key)

        # a pair takes ~0.1 s to match and detect on a loaded machine: resend each second
        return f.good(left_pub, image(0, stamp), answer, what, timeout=20.0, resend=1.0)

    good_pair_answered("pair")
    start = len(out)
    case_of: dict = {}  # stamp -> the hostile pair under it
    for side, (pub, other) in enumerate(((left_pub, right_pub), (right_pub, left_pub))):
        for case, what, msg in fm.images(lambda: image(side, f.stamp()), f.rng):
            partner = image(1 - side, msg.header.stamp)
            case_of[_stamp_key(msg)] = (case, f"{'left' if side == 0 else 'right'} {what}")
            f.send(pub, (case, case_of[_stamp_key(msg)][1], msg))
            other.publish(partner)
    for case, what, msg in fm.images(lambda: image(0, f.stamp()), f.rng):
        case_of[_stamp_key(msg)] = (case, f"both {what}")
        f.send(left_pub, (case, f"both {what}", msg))
        right = image(1, msg.header.stamp)
        for key in ("height", "width", "step", "data", "encoding", "is_bigendian"):
            setattr(right, key, getattr(msg, key))
        f.send(right_pub, (case, f"both {what}", right))
    for case, what, msg in fm.with_stamps(lambda: image(0, f.stamp()), lambda: f.now().nanoseconds):
        f.send(left_pub, (case, what, msg))
        right = image(1, msg.header.stamp)
        f.send(right_pub, (case, what, right))
    tiny = [m for _, _, m in fm.images(lambda: numpy_to_image(np.zeros((6, 8, 3), np.uint8), "rgb8"), f.rng)]
    f.burst(left_pub, tiny, BURST // 2)
    f.burst(right_pub, tiny, BURST // 2)
    good_pair_answered("pair after the hostile ones")
    # a point for a hostile image is a detection in pixels that cannot be read (8-bit data has no byte order)
    detected = [(case_of[_stamp_key(m)], m.point) for m, _ in out[start:] if _stamp_key(m) in case_of]
    assert [(c, p) for c, p in detected if not c[1].endswith("big-endian flag on 8-bit data")] == []
    f.alive()


def _write_camera_to_base(path) -> str:
    from vs_control.rigid_fit import RigidFit, save_fit

    save_fit(path, RigidFit(np.eye(3), np.zeros(3), 1.0), "base_link", "left_camera_optical_frame")
    return str(path)


REACHABLE = (0.3, 0.0, 0.6)  # base_link, m: inside the workspace box and the HP3JC's reach


def _point(xyz, stamp, frame_id: str):
    from vs_runtime.interfaces import PointStamped

    msg = PointStamped()
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    msg.point.x, msg.point.y, msg.point.z = (float(v) for v in xyz)
    return msg


def _point_cases(f: Fuzz, good, frames=("", "world", "x" * 300)) -> list[fm.Hostile]:
    cases = list(fm.bad_floats(good, f.rng)) + list(fm.with_stamps(good, lambda: f.now().nanoseconds))
    for frame in frames:
        msg = good()
        if msg.header.frame_id != frame:
            msg.header.frame_id = frame
            cases.append(("array", f"frame_id {frame[:20]!r}", msg))
    return cases


def test_nxc100_controller_under_fuzz(fuzz, tmp_path):
    """No goal from a hostile target point; a good one still becomes its goal."""
    from vs_runtime.interfaces import PointStamped

    f = fuzz("vs_control", "nxc100_controller",
             f"calibration.camera_to_base:={_write_camera_to_base(tmp_path / 'camera_to_base.yaml')}")
    pub = f.publisher(PointStamped, "target/point")
    out = f.listen(PointStamped, "goal")

    def good():
        return _point(REACHABLE, f.stamp(), "left_camera_optical_frame")

    def goal_for(msg):
        key = _stamp_key(msg)
        return lambda: _first_after(out, 0, _stamp_key, key)

    f.connected()
    f.good_fresh(pub, good, goal_for, "target")
    start = len(out)
    cases = _point_cases(f, good, frames=("world", "x" * 300))  # no frame_id is the camera's, as documented
    case_of = {_stamp_key(m): (c, w) for c, w, m in cases}
    f.send_all(pub, cases)
    f.burst(pub, [m for _, _, m in cases])
    goal = f.good_fresh(pub, good, goal_for, "target after the hostile ones")
    assert [goal.point.x, goal.point.y, goal.point.z] == pytest.approx(REACHABLE)
    assert [(case_of[_stamp_key(g)], g.point) for g, _ in out[start:] if _stamp_key(g) in case_of] == []
    f.alive()


def test_nxc100_driver_under_fuzz(fuzz):
    """No move from a hostile goal or joint state; a good goal still starts its move."""
    from vs_drivers.nxc100_backends import JOINT_NAMES
    from vs_runtime.interfaces import Bool, DiagnosticStatus, JointState, PointStamped
    from vs_runtime.ros import qos_profile_latched

    f = fuzz("vs_drivers", "nxc100_driver")
    goal_pub = f.publisher(PointStamped, "goal", 100)
    states_pub = f.publisher(JointState, "sim/joint_states")
    e_stop = f.publisher(Bool, "e_stop", qos_profile_latched)
    e_stop.publish(Bool(data=False))
    moves = f.listen(JointState, "sim/joint_command")
    status = f.listen(DiagnosticStatus, "move_status")
    q = [0.0] * 6

    def states():
        msg = JointState(name=list(JOINT_NAMES), position=list(q), velocity=[0.0] * 6, effort=[])
        msg.header.stamp = f.stamp()
        return msg

    f.stream(lambda: states_pub.publish(states()), 0.02)
    f.connected()

    def good():
        return _point(REACHABLE, f.stamp(), "base_link")

    def taken_after(n: int):
        """The driver has taken the n-th goal: refused it, or held it while the e-stop was not known yet (a
        count of refusals alone lags by every goal held at start, and then no goal seems answered)."""
        return lambda: any(int(dict((kv.key, kv.value) for kv in s.values).get("received", -1)) >= n
                           for s, _ in status[-5:])

    cases = _point_cases(f, good)
    sent = 0
    for case in cases:
        sent += 1
        f.send(goal_pub, case, answered=lambda m, n=sent: taken_after(n))
    # hostile encoders while no goal is queued, then a good goal: a move to its joint target, not from NaN
    for case in list(fm.bad_floats(states, f.rng, random_combinations=5)) + list(fm.joint_states(states, f.rng)):
        f.send(states_pub, case)
    f.burst(goal_pub, [m for _, _, m in cases])
    assert f.motions("sim/joint_command", lambda m: True) == []
    move = f.good(goal_pub, good(), lambda: moves[0][0] if moves else None, "goal after the hostile ones")
    assert all(math.isfinite(v) for v in list(move.position) + list(move.velocity)), move
    f.alive()


# --------------------------------------------------------------------------- stereo IBVS


def test_stereo_servo_under_fuzz(fuzz):
    """Hostile left/right features or joint states give the null command; good ones still move the arm."""
    from vs_control.pa10 import Pa10
    from vs_control.stereo_rig import ParallelStereoRig, target_points
    from vs_control.stereo_servo import CONTROL_DEFAULTS
    from vs_runtime.interfaces import JointState, PolygonStamped

    rig = ParallelStereoRig.from_params(CONTROL_DEFAULTS)
    seen = rig.project(target_points([0.02, 0.01, 0.55], CONTROL_DEFAULTS["target.half_side"]))
    names = list(Pa10.joint_names)
    q = [0.0, 0.3, 0.0, 1.2, 0.0, 0.8, 0.0]
    f = fuzz("vs_control", "stereo_servo")
    left_pub = f.publisher(PolygonStamped, "left/features")
    right_pub = f.publisher(PolygonStamped, "right/features")
    js_pub = f.publisher(JointState, "joint_states")
    out = f.listen(JointState, "joint_velocity_cmd")
    f.connected()

    def joint_states():
        msg = JointState(name=list(names), position=list(q), velocity=[0.0] * 7, effort=[])
        msg.header.stamp = f.stamp()
        return msg

    def pair(stamp):
        return _polygon(seen[:, :2], stamp), _polygon(seen[:, 2:], stamp)

    def ask(what: str, stamp=None) -> list[float]:
        stamp = stamp or f.stamp()
        left, right = pair(stamp)

        class Both:  # each resend sends both halves: after a burst either may have been dropped
            @staticmethod
            def publish(_msg) -> None:
                right_pub.publish(right)
                left_pub.publish(left)

        m = f.good(Both, left, lambda: _first_after(out, 0, _stamp_key, _stamp_key(left)), what)
        return list(m.velocity)

    def is_motion(m) -> bool:
        return not _finite_zero(m.velocity)

    # 1. joint states never valid: null commands
    for case in list(fm.bad_floats(joint_states, f.rng)) + list(fm.joint_states(joint_states, f.rng)) \
            + list(fm.with_stamps(joint_states, lambda: f.now().nanoseconds)):
        f.send(js_pub, case)
        assert _finite_zero(ask(f"features after the joint state {case[1]}")), f"moved on the joint state {case[1]}"
    # 2. valid joint states: the reference
    f.stream(lambda: js_pub.publish(joint_states()), 0.02)
    f.spin_until(lambda: not _finite_zero(ask("features with joint states")), 10.0, "a moving command")
    # 3. hostile features in either image (the other good), or both
    start = len(out)
    for side, (pub, other) in enumerate(((left_pub, right_pub), (right_pub, left_pub))):
        def good_side(side=side):
            return pair(f.stamp())[side]

        for case, what, msg in _feature_cases(f, good_side):
            other.publish(pair(msg.header.stamp)[1 - side])
            f.send(pub, (case, f"{'left' if side == 0 else 'right'} {what}", msg),
                   answered=lambda m: _answer_by(out, _stamp_key, _stamp_key(m)), timeout=0.5)
    for case, what, msg in fm.with_stamps(lambda: pair(f.stamp())[0], lambda: f.now().nanoseconds):
        right_pub.publish(pair(msg.header.stamp)[1])
        f.send(left_pub, (case, f"both {what}", msg), answered=lambda m: _answer_by(out, _stamp_key, _stamp_key(m)),
               timeout=0.5)
    # 4. the burst: pairs of hostile features
    hostile = [m for _, _, m in _feature_cases(f, lambda: pair(f.stamp())[0])]
    f.burst(left_pub, hostile, BURST // 2)
    f.burst(right_pub, [pair(m.header.stamp)[1] for m in hostile], BURST // 2)
    # fresh pairs until one is answered with motion: the first may wait behind the burst until it is stale
    f.spin_until(lambda: not _finite_zero(ask("features after the hostile ones")), 20.0, "a moving command")
    assert f.motions("joint_velocity_cmd", is_motion, start) == []
    f.alive()


# --------------------------------------------------------------------------- velocity drivers


def _driver_under_fuzz(f: Fuzz, commands: dict, backend: dict, encoders: dict, e_stop) -> tuple[dict, dict]:
    """A velocity driver: hostile commands and encoder states never make its backend move; a good command does.
    Returns the publishers it made (command topic -> publisher, encoder topic -> publisher).

    ``commands``: topic -> (type, good factory); ``backend``: topic -> (type, motion predicate);
    ``encoders``: topic -> (type, good factory, hostile generator, gates): with ``gates``, the driver must not
    move before a valid state of it (so a good command after only hostile ones must not move); without, the
    hostile states are only sent (the driver commands velocities without reading them).
    """
    from vs_runtime.interfaces import Bool

    cmd_pubs = {t: f.publisher(ty, t) for t, (ty, _) in commands.items()}
    enc_pubs = {t: f.publisher(ty, t) for t, (ty, _, _, _) in encoders.items()}
    e_stop.publish(Bool(data=False))
    for topic, (ty, _) in backend.items():
        f.listen(ty, topic)
    f.connected()

    def answer_on(topic: str):
        def answered(msg):
            return _answer_by(f.outputs[topic], _stamp_key, _stamp_key(msg))
        return answered

    pairs = list(zip(commands, backend))  # each command topic answers on its backend topic

    def moved(start: int) -> list:
        return [hit for topic, (_, is_motion) in backend.items() for hit in f.motions(topic, is_motion, start)]

    def ask(what: str) -> None:
        for cmd_topic, out_topic in pairs:
            msg = commands[cmd_topic][1]()
            key = _stamp_key(msg)
            m = f.good(cmd_pubs[cmd_topic], msg, lambda: _first_after(f.outputs[out_topic], 0, _stamp_key, key), what)
            assert backend[out_topic][1](m), f"the good {cmd_topic} did not move: {m}"

    # 1. encoders never valid: a good command must not move
    for topic, (_, good_state, hostile, gates) in encoders.items():
        for case in hostile(good_state):
            f.send(enc_pubs[topic], case)
            if not gates:
                continue
            for cmd_topic, out_topic in pairs:
                msg = commands[cmd_topic][1]()
                key = _stamp_key(msg)
                m = f.good(cmd_pubs[cmd_topic], msg, lambda: _first_after(f.outputs[out_topic], 0, _stamp_key, key),
                           f"{cmd_topic} after the encoder state {case[1]}")
                assert not backend[out_topic][1](m), f"{f.name} moved on the encoder state {case[1]}: {m}"
    # 2. valid encoders: a good command moves
    for topic, (_, good_state, _, _) in encoders.items():
        f.stream(lambda p=enc_pubs[topic], g=good_state: p.publish(g()), 0.02)
    ask("command with valid encoders")
    # 3. hostile commands: every answer is a stop
    start = {t: len(f.outputs[t]) for t in backend}
    hostile: dict[str, list] = {}
    for cmd_topic, out_topic in pairs:
        _, good = commands[cmd_topic]
        cases = list(fm.bad_floats(good, f.rng)) + list(fm.with_stamps(good, lambda: f.now().nanoseconds))
        if cmd_topic.endswith("cmd") and "JointState" in type(good()).__name__:
            cases += list(fm.joint_states(good, f.rng))
        hostile[cmd_topic] = f.send_all(cmd_pubs[cmd_topic], cases, answered=answer_on(out_topic), timeout=0.5)
    hits = moved(min(start.values()))
    assert hits == [], f"{f.name} moved on: {sorted({cur[1] for cur, _ in hits})}; first: {hits[0]}"
    # 4. the burst
    for cmd_topic, msgs in hostile.items():
        f.burst(cmd_pubs[cmd_topic], msgs, BURST // len(hostile))
    ask("command after the hostile ones")
    assert [hit for t, (_, is_motion) in backend.items() for hit in f.motions(t, is_motion, start[t])] == []
    f.alive()
    return cmd_pubs, enc_pubs


def test_arm_driver_under_fuzz(fuzz):
    from vs_control.pa10 import Pa10
    from vs_runtime.interfaces import Bool, JointState
    from vs_runtime.ros import qos_profile_latched

    names = list(Pa10.joint_names)
    f = fuzz("vs_drivers", "arm_driver")
    e_stop = f.publisher(Bool, "e_stop", qos_profile_latched)

    def command():
        msg = JointState(name=list(names), position=[], velocity=[0.1, -0.1, 0.05, 0.1, -0.05, 0.1, 0.02], effort=[])
        msg.header.stamp = f.stamp()
        return msg

    def encoders():
        msg = JointState(name=list(names), position=[0.0, 0.3, 0.0, 1.2, 0.0, 0.8, 0.0], velocity=[0.0] * 7, effort=[])
        msg.header.stamp = f.stamp()
        return msg

    def hostile_encoders(good):
        yield from fm.bad_floats(good, f.rng, skip=lambda p: p[0] != "position")
        yield from fm.joint_states(good, f.rng)

    _driver_under_fuzz(f, {"joint_velocity_cmd": (JointState, command)},
                       {"sim/joint_velocity": (JointState, lambda m: not _finite_zero(m.velocity))},
                       {"sim/joint_states": (JointState, encoders, hostile_encoders, True)}, e_stop)


def test_pioneer_driver_under_fuzz(fuzz):
    from vs_runtime.interfaces import Bool, JointState, Odometry, TwistStamped
    from vs_runtime.ros import qos_profile_latched

    f = fuzz("vs_drivers", "pioneer_driver")
    e_stop = f.publisher(Bool, "e_stop", qos_profile_latched)

    def cmd_vel():
        msg = TwistStamped()
        msg.header.stamp = f.stamp()
        msg.twist.linear.x, msg.twist.angular.z = 0.1, 0.05
        return msg

    def head():
        msg = JointState(name=["pan", "tilt"], position=[], velocity=[0.1, -0.05], effort=[])
        msg.header.stamp = f.stamp()
        return msg

    def odom():
        msg = Odometry()
        msg.header.stamp = f.stamp()
        msg.pose.pose.orientation.w = 1.0
        return msg

    def joints():
        msg = JointState(name=["pan", "tilt"], position=[0.0, 0.0], velocity=[0.0, 0.0], effort=[])
        msg.header.stamp = f.stamp()
        return msg

    def hostile_joints(good):
        yield from fm.bad_floats(good, f.rng, skip=lambda p: p[0] != "position")

    def hostile_odom(good):
        yield from fm.bad_floats(good, f.rng, skip=lambda p: "covariance" in p, random_combinations=5)

    _driver_under_fuzz(f, {"cmd_vel": (TwistStamped, cmd_vel), "pan_tilt/cmd": (JointState, head)},
                       {"sim/cmd_vel": (TwistStamped, lambda m: not _finite_zero([m.twist.linear.x, m.twist.angular.z])),
                        "sim/pan_tilt/cmd": (JointState, lambda m: not _finite_zero(m.velocity))},
                       {"sim/odom": (Odometry, odom, hostile_odom, False),
                        "sim/joint_states": (JointState, joints, hostile_joints, False)},
                       e_stop)


# --------------------------------------------------------------------------- the simulator


def _sim_under_fuzz(f: Fuzz, at_rest: dict[str, Callable[[object], bool]], commands: list[tuple[object, list]]) -> None:
    """Each hostile command in turn, two simulation steps under each, then all of them in a burst: every state
    the simulator reports meanwhile must be the robot at rest where it started (``at_rest``: state topic ->
    whether a state of it is; the first topic is reported every step)."""
    states = f.outputs[next(iter(at_rest))]

    def stepped(_msg):  # two steps under each input: a command it takes acts before the next input replaces it
        n = len(states)
        return lambda: len(states) >= n + 2

    for pub, cases in commands:
        f.send_all(pub, cases, answered=stepped)
    for pub, cases in commands:
        f.burst(pub, [m for _, _, m in cases], BURST // len(commands))
    n = len(states)
    f.spin_until(lambda: len(states) > n + 5, 10.0, "the simulator steps on")
    # the first state away from rest, and the input in flight then (the robot stays where it went: later ones follow)
    moved = [(cur, topic, m) for topic, rest in at_rest.items() for m, cur in f.outputs[topic]
             if cur[0] != "good" and not rest(m)]
    assert moved == [], f"the robot moved on {moved[0][0]}: {moved[0][1]} {moved[0][2]}"


def _same(values, reference) -> bool:
    return len(values) == len(reference) and all(math.isfinite(a) and abs(a - b) < 1e-9
                                                 for a, b in zip(values, reference))


def test_sim_stereo_arm_under_fuzz(fuzz):
    """The simulated arm (the robot itself): hostile joint rates never move it, nor crash the simulator."""
    from vs_runtime.interfaces import Bool, JointState

    f = fuzz("vs_sim", "sim", "scene:=stereo_ibvs", "time_step:=0.0033333333333333335")  # 30 Hz camera, 10 steps
    cmd = f.publisher(JointState, "sim/joint_velocity")
    blackout = f.publisher(Bool, "sim/camera_blackout")
    states = f.listen(JointState, "sim/joint_states")
    f.connected(timeout=60.0)
    f.spin_until(lambda: states, 30.0, "sim/joint_states")
    names = list(states[-1][0].name)
    q0 = list(states[-1][0].position)

    def zero_rates():
        msg = JointState(name=list(names), position=[], velocity=[0.0] * len(names), effort=[])
        msg.header.stamp = f.stamp()
        return msg

    cases = list(fm.bad_floats(zero_rates, f.rng)) + list(fm.joint_states(zero_rates, f.rng)) \
        + list(fm.with_stamps(zero_rates, lambda: f.now().nanoseconds))
    f.burst(blackout, [Bool(data=bool(i % 2)) for i in range(7)], 1000)
    _sim_under_fuzz(f, {"sim/joint_states": lambda m: _same(m.position, q0)}, [(cmd, cases)])
    moving = zero_rates()
    moving.velocity = [0.05] * len(names)
    f.good(cmd, moving, lambda: None if _same(states[-1][0].position, q0) else True,
           "joint rates after the hostile ones")
    f.alive()


# a camera of few pixels: the scenes render every frame, and no test here looks at them
SMALL_CAMERA = ("camera.width:=64", "camera.height:=48", "camera.fx:=58.0", "camera.fy:=58.0", "camera.cx:=31.5",
                "camera.cy:=23.5")


def test_sim_marco_under_fuzz(fuzz):
    """The simulated Pioneer and its head: hostile base or head commands never move them, nor crash the simulator."""
    from vs_runtime.interfaces import JointState, Odometry, TwistStamped

    f = fuzz("vs_sim", "sim", "scene:=marco", *SMALL_CAMERA)
    base = f.publisher(TwistStamped, "sim/cmd_vel")
    head = f.publisher(JointState, "sim/pan_tilt/cmd")
    odom, joints = f.listen(Odometry, "sim/odom"), f.listen(JointState, "sim/joint_states")
    f.connected(timeout=60.0)
    f.spin_until(lambda: odom and joints, 30.0, "sim/odom and sim/joint_states")

    def pose(m) -> list[float]:
        p, o = m.pose.pose.position, m.pose.pose.orientation
        return [p.x, p.y, p.z, o.x, o.y, o.z, o.w, m.twist.twist.linear.x, m.twist.twist.angular.z]

    pose0, head0 = pose(odom[-1][0]), list(joints[-1][0].position) + [0.0, 0.0]

    def stop():
        msg = TwistStamped()
        msg.header.stamp = f.stamp()
        return msg

    def hold():
        msg = JointState(name=["pan", "tilt"], position=[], velocity=[0.0, 0.0], effort=[])
        msg.header.stamp = f.stamp()
        return msg

    now = lambda: f.now().nanoseconds
    base_cases = list(fm.bad_floats(stop, f.rng)) + list(fm.with_stamps(stop, now))
    head_cases = list(fm.bad_floats(hold, f.rng)) + list(fm.joint_states(hold, f.rng)) + list(fm.with_stamps(hold, now))
    _sim_under_fuzz(f, {"sim/odom": lambda m: _same(pose(m), pose0),
                        "sim/joint_states": lambda m: _same(list(m.position) + list(m.velocity), head0)},
                    [(base, base_cases), (head, head_cases)])
    forward, turn = stop(), hold()
    forward.twist.linear.x, turn.velocity = 0.1, [0.2, 0.0]
    f.good(base, forward, lambda: None if _same(pose(odom[-1][0]), pose0) else True, "cmd_vel after the hostile ones")
    f.good(head, turn, lambda: None if _same(list(joints[-1][0].position), head0[:2]) else True,
           "pan rate after the hostile ones")
    f.alive()


@pytest.mark.parametrize("law", ["ibvs", "pbvs"])
def test_sim_icaro_under_fuzz(fuzz, law):
    """The simulated I.Ca.Ro. with its torque loop in the simulator (the default design): hostile vision samples,
    stamped on the simulated clock or not, never move the platform (it stays braked, as before any sample), nor
    crash the simulator, and a good sample after them servoes it."""
    from vs_control.icaro_controller_node import PARAMETERS
    from vs_runtime.interfaces import Clock, JointState, PointStamped, PolygonStamped
    from vs_runtime.ros import QoSProfile, ReliabilityPolicy, Time

    # free running (icaro_sim.yaml's lockstep waits for a camera reader, and for cvs's answers), at a third of
    # real time: a good sample is stamped with this process's last /clock, and on a loaded machine the wall time
    # until the loop takes it would otherwise make it older than vision.max_age (0.1 s of simulated time)
    f = fuzz("vs_sim", "sim", "scene:=icaro", f"control.law:={law}", 'lockstep.topics:=[""]',
             "real_time_factor:=0.33")
    feat_pub, point_pub = f.publisher(PolygonStamped, "features"), f.publisher(PointStamped, "target/point")
    states = f.listen(JointState, "sim/joint_states")
    clock = f.listen(Clock, "/clock", QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
    f.connected(timeout=60.0, publishes=[feat_pub] + ([point_pub] if law == "pbvs" else []), hears=[])
    f.spin_until(lambda: states and clock, 30.0, "sim/joint_states and /clock")
    q0 = np.array(states[-1][0].position)

    def sim_ns() -> int:  # the loop's time base: a wall-clock stamp is far in its future
        return clock[-1][0].clock.sec * S + clock[-1][0].clock.nanosec

    def sim_now():  # a stamp of its own: the cases change theirs
        return Time(nanoseconds=sim_ns()).to_msg()

    s_d = np.asarray(PARAMETERS["control.ibvs.s_d"], float).reshape(4, 2)

    def features():  # the taught view a few pixels off
        return _polygon(s_d + [[3.0, -2.0]] * 4, sim_now())

    def point():  # t_B 2 mm off t_d
        return _point(np.asarray(PARAMETERS["control.t_d"]) + [0.002, -0.001, 0.0], sim_now(), "camera_optical_frame")

    lost = [c for c in fm.polygons(features, f.rng) if len(c[2].polygon.points) != 4]
    if law == "ibvs":
        cases = [(feat_pub, list(fm.bad_floats(features, f.rng, skip=lambda p: p[-1] == "z"))
                  + list(fm.with_stamps(features, sim_ns)) + list(fm.with_stamps(features, lambda: f.now().nanoseconds))
                  + list(fm.polygons(features, f.rng)))]
        good_pub, good = feat_pub, features
    else:
        cases = [(point_pub, list(fm.bad_floats(point, f.rng)) + list(fm.with_stamps(point, sim_ns))
                  + list(fm.with_stamps(point, lambda: f.now().nanoseconds))), (feat_pub, lost)]
        good_pub, good = point_pub, point
    # held: no force on any carriage (the loop brakes), and the brakes keep it where it was (they let it creep
    # by micrometres under its weight)
    def held(m) -> bool:
        return not np.any(m.effort) and np.abs(np.array(m.position) - q0).max() < 1e-4

    _sim_under_fuzz(f, {"sim/joint_states": held}, cases)
    # each resend stamped afresh on the simulated clock: one that a loaded machine delays past max_age stays stale
    f.good_fresh(good_pub, good, lambda _: lambda: None if held(states[-1][0]) else True,
                 f"a good {law} sample after the hostile ones", timeout=20.0, resend=0.2)
    # and it goes on servoing on fresh samples: none of the hostile ones holds the later ones back (a stamp far
    # ahead of the simulated clock, taken, would: samples are taken in their order, and it would servo on the
    # good one before it and hold for good after). On a loaded machine some samples reach the loop older than
    # vision.max_age, and it holds for those frames: so, servoing again and again, not at every frame
    f.stream(lambda: good_pub.publish(good()), 0.02)
    start = sim_ns()
    f.spin_until(lambda: sim_ns() > start + 2 * S, 60.0, "two simulated seconds of servoing")
    late = [m for m, _ in states if m.header.stamp.sec * S + m.header.stamp.nanosec > start + S]
    servoing = sum(bool(np.any(m.effort)) for m in late)
    assert servoing >= len(late) // 3 and servoing >= 5, \
        f"the loop stopped servoing on fresh samples: {servoing} of {len(late)} frames in the last second"
    f.alive()


def test_sim_nxc100_under_fuzz(fuzz):
    """The simulated HP3JC: hostile point-to-point moves never move it, nor crash the simulator."""
    from vs_runtime.interfaces import JointState
    from vs_sim.hp3jc_model import JOINT_NAMES

    f = fuzz("vs_sim", "sim", "scene:=nxc100", "renderer:=tiny", *SMALL_CAMERA)
    cmd = f.publisher(JointState, "sim/joint_command")
    states = f.listen(JointState, "sim/joint_states")
    f.connected(timeout=60.0)
    f.spin_until(lambda: states, 30.0, "sim/joint_states")
    q0 = list(states[-1][0].position)
    rest = q0 + [0.0] * len(q0)

    def stay():  # a move to where the arm is: a speed it takes, however large, moves nothing
        msg = JointState(name=list(JOINT_NAMES), position=list(q0), velocity=[0.5] * len(q0), effort=[])
        msg.header.stamp = f.stamp()
        return msg

    cases = list(fm.bad_floats(stay, f.rng)) + list(fm.joint_states(stay, f.rng)) \
        + list(fm.with_stamps(stay, lambda: f.now().nanoseconds))
    _sim_under_fuzz(f, {"sim/joint_states": lambda m: _same(list(m.position) + list(m.velocity), rest)},
                    [(cmd, cases)])
    move = stay()
    move.position = [q0[0] + 0.2, *q0[1:]]
    f.good(cmd, move, lambda: None if _same(list(states[-1][0].position), q0) else True,
           "a move after the hostile ones")
    f.alive()


# --------------------------------------------------------------------------- robot_state and the live view


def test_robot_state_under_fuzz(fuzz):
    """No transform on /tf from a hostile joint state but the URDF's at its positions, finite and validly stamped;
    a good joint state after them still gets its transforms."""
    from vs_common.stamps import stamp_ns
    from vs_common.tf import TF_QOS, TF_STATIC_LISTENER_QOS
    from vs_common.transforms import from_position_quaternion
    from vs_control.urdf import KinematicTree
    from vs_runtime.interfaces import JointState, String, TFMessage
    from vs_runtime.ros import qos_profile_latched

    f = fuzz("vs_drivers", "robot_state", "robot.model:=marco")
    pub = f.publisher(JointState, "joint_states")
    tf, static = f.listen(TFMessage, "/tf", TF_QOS), f.listen(TFMessage, "/tf_static", TF_STATIC_LISTENER_QOS)
    description = f.listen(String, "robot_description", qos_profile_latched)
    f.connected()
    f.spin_until(lambda: description and static, 10.0, "robot_description and /tf_static")
    tree = KinematicTree.from_urdf(description[-1][0].data)
    by_child = {j.child: j for j in tree.moving.values()}

    def matrix(t) -> np.ndarray:
        r, p = t.transform.rotation, t.transform.translation
        return from_position_quaternion((p.x, p.y, p.z), (r.x, r.y, r.z, r.w))

    assert sorted((t.child_frame_id, t.header.frame_id) for t in static[-1][0].transforms) \
        == sorted((j.child, j.parent) for j in tree.fixed)
    for t in static[-1][0].transforms:
        assert matrix(t) == pytest.approx({j.child: j for j in tree.fixed}[t.child_frame_id].origin, abs=1e-12)

    def expected(joint, q: float) -> np.ndarray:
        """The URDF's transform at ``q``, from the half angle: any finite angle has one (scipy's rotation vector
        overflows beyond ~1e154)."""
        axis = np.asarray(joint.axis)
        return joint.origin @ from_position_quaternion((0.0, 0.0, 0.0), [*(axis * math.sin(q / 2)), math.cos(q / 2)])

    sent: dict[tuple[int, int], list] = {}

    def joint_states(pan: float = 0.1, tilt: float = -0.05):
        msg = JointState(name=["pan", "tilt"], position=[pan, tilt], velocity=[0.0, 0.0], effort=[])
        msg.header.stamp = f.stamp()
        return msg

    cases = list(fm.bad_floats(joint_states, f.rng)) + list(fm.joint_states(joint_states, f.rng)) \
        + list(fm.with_stamps(joint_states, lambda: f.now().nanoseconds))
    for _, _, msg in cases:
        sent.setdefault(_stamp_key(msg), []).append(msg)
    start = len(tf)
    f.send_all(pub, cases)
    f.burst(pub, [m for _, _, m in cases])

    def wrong(t) -> str | None:
        """Why the transform ``t`` is not one the URDF gives for a joint state sent under its stamp, else None."""
        p, r = t.transform.translation, t.transform.rotation
        if not all(map(math.isfinite, (p.x, p.y, p.z, r.x, r.y, r.z, r.w))):
            return "not finite"
        try:
            stamp_ns(t.header.stamp)
        except ValueError as exc:
            return str(exc)
        joint = by_child.get(t.child_frame_id)
        if joint is None or t.header.frame_id != joint.parent:
            return "no joint of the URDF"
        for msg in sent.get(_stamp_key(t), []):
            names, positions = list(msg.name), list(msg.position)
            if names.count(joint.name) == 1 and len(positions) == len(names):
                q = positions[names.index(joint.name)]
                if math.isfinite(q) and np.allclose(matrix(t), expected(joint, q), atol=1e-9):
                    return None
        return "not the joint's at any position sent under its stamp, once named"

    # the good joint state's transforms come after every hostile one's (reliable delivery keeps the writer's
    # order): once they are in, every transform the hostile ones gave is, and the good ones are checked with them
    good = joint_states(0.3, -0.2)
    sent[_stamp_key(good)] = [good]
    answer = f.good(pub, good, lambda: _first_after(tf, start, lambda m: _stamp_key(m.transforms[0]),
                                                _stamp_key(good)), "joint state")
    assert sorted(t.child_frame_id for t in answer.transforms) == sorted(by_child)
    f.alive()
    bad = [(cur, t.child_frame_id, why) for m, cur in tf[start:] for t in m.transforms if (why := wrong(t))]
    assert bad == [], f"{len(bad)} wrong transforms on /tf; first: {bad[0]}"


def test_foxglove_view_under_fuzz(fuzz):
    """The live view's own subscriptions (features, desired_features, read while a Foxglove client watches their
    annotations or error): hostile polygons on either, and a burst, give no non-finite error; a good pair after
    them still gives its error."""
    import json

    from foxglove_client import FoxgloveClient
    from vs_runtime.interfaces import PolygonStamped
    from vs_runtime.ros import qos_profile_latched

    f = fuzz("vs_tools", "foxglove_view", "port:=0")
    line = f.watch.wait_for(lambda text: "Foxglove WebSocket server on" in text, 30.0)
    assert line, f.watch.text()[-3000:]
    client = FoxgloveClient("127.0.0.1", int(re.search(r"ws://127\.0\.0\.1:(\d+)", line).group(1)))
    try:
        annotations, error = f"{NS}/features/annotations", f"{NS}/features/error"
        f.spin_until(lambda: client.poll() is not None and {annotations, error} <= set(client.channels), 20.0,
                     "the view advertises its annotations and error")
        client.subscribe(annotations, error)
        received: dict[str, list] = {annotations: [], error: []}

        def collect() -> None:
            for channel, _, payload in client.poll():
                received[channel["topic"]].append(payload)

        f.stream(collect, 0.0)
        feat_pub = f.publisher(PolygonStamped, "features")
        desired_pub = f.publisher(PolygonStamped, "desired_features", qos_profile_latched)
        f.connected(hears=[])  # the view reads features once the client watches

        def features():
            return _polygon(SEEN, f.stamp(), "camera_optical_frame")

        def desired():
            return _polygon(DESIRED, f.stamp(), "camera_optical_frame")

        desired_pub.publish(desired())
        f.send_all(feat_pub, _feature_cases(f, features))
        for case in _feature_cases(f, desired):  # each hostile s* is the one the next features are compared with
            f.send(desired_pub, case)
            feat_pub.publish(features())
        f.burst(feat_pub, [m for _, _, m in _feature_cases(f, features)], BURST // 2)
        f.burst(desired_pub, [m for _, _, m in _feature_cases(f, desired)], BURST // 2)
        f.alive()
        desired_pub.publish(desired())
        msg = features()
        stamp = {"sec": msg.header.stamp.sec, "nsec": msg.header.stamp.nanosec}
        expected = (SEEN.astype(np.float32) - DESIRED.astype(np.float32)).ravel()
        errors = lambda: [json.loads(p) for p in received[error]]  # noqa: E731
        # the features may overtake the last of the burst's desired ones (another topic): resent until compared
        # with the good s*
        f.good(feat_pub, msg, lambda: next((e for e in errors() if e["timestamp"] == stamp
                                            and np.allclose(e["e"], expected, atol=1e-3)), None),
               "features with the desired ones", resend=0.2)
        not_finite = [e for e in errors() if not all(map(math.isfinite, [*e["e"], e["norm"], e["max"]]))]
        assert not_finite == [], f"{len(not_finite)} errors not finite; first: {not_finite[0]}"
        assert len(received[annotations]) > len(received[error]) > 0
        f.alive()
    finally:
        client.close()


# --------------------------------------------------------------------------- I.Ca.Ro. driver, vision unit, calibrator


def _diagnostics_of(f: Fuzz, prefix: str) -> Callable[[], dict | None]:
    """The latest /diagnostics status of the node (name starting with ``prefix``): its values and its message."""
    from vs_runtime.interfaces import DiagnosticArray

    out = f.listen(DiagnosticArray, "/diagnostics")

    def latest() -> dict | None:
        for m, _ in reversed(out):
            for s in m.status:
                if s.name.startswith(prefix):
                    return {**{kv.key: kv.value for kv in s.values}, "message": s.message}
        return None

    return latest


def test_icaro_driver_under_fuzz(fuzz):
    """The torque driver (backend sim): no force from a hostile effort_cmd or simulator state, none beyond the
    drives' limits or not finite ever; a simulator that stops or reports other joints, the e-stop and the
    gripper flapping, and commands stamped before the e-stop's release get zero torque with the brakes; good
    commands after all of it move again, and the driver says why it refused."""
    from vs_control.icaro import JOINT_NAMES
    from vs_drivers.icaro_driver_node import PARAMETERS, STROKE_MARGIN
    from vs_runtime.interfaces import Bool, Clock, JointState
    from vs_runtime.ros import qos_profile_latched

    limit = PARAMETERS["joints.effort_max"][0]
    readable = (PARAMETERS["joints.position_min"][0] - STROKE_MARGIN,
                PARAMETERS["joints.position_max"][0] + STROKE_MARGIN)
    # max_command_age 0.9 s: a command stamped before the e-stop's release still arrives fresh (the bad stamps
    # are a second or more away)
    f = fuzz("vs_drivers", "icaro_driver", "backend:=sim", "max_command_age:=0.9")
    e_stop = f.publisher(Bool, "e_stop", qos_profile_latched)
    gripper_pub = f.publisher(Bool, "gripper/cmd")
    clock_pub = f.publisher(Clock, "/clock")
    brakes = f.listen(Bool, "sim/brakes", qos_profile_latched)
    gripper = f.listen(Bool, "sim/gripper", qos_profile_latched)
    diagnostics = _diagnostics_of(f, "icaro_driver")
    names = list(JOINT_NAMES)

    def command(efforts=(120.0, -80.0, 60.0), stamp=None):
        msg = JointState(name=list(names), position=[], velocity=[], effort=[float(v) for v in efforts])
        msg.header.stamp = stamp or f.stamp()
        return msg

    def sim_state(joints=names):
        msg = JointState(name=list(joints), position=[0.3, 0.31, 0.29], velocity=[0.0] * 3, effort=[0.0] * 3)
        msg.header.stamp = f.stamp()
        return msg

    def hostile_states(good):
        """Positions no carriage has (a NaN, or beyond its stroke), rates or efforts that are not finite; malformed
        arrays. (A finite rate or effort, however large, moves nothing in the driver: the controller judges it.)"""
        for case in fm.bad_floats(good, f.rng, random_combinations=5):
            m = case[2]
            if not all(math.isfinite(v) for v in (*m.velocity, *m.effort)) or \
                    not all(readable[0] <= q <= readable[1] for q in m.position):
                yield case
        yield from fm.joint_states(good, f.rng)

    def moves(m) -> bool:
        return not _finite_zero(m.effort)

    cmd_pubs, state_pubs = _driver_under_fuzz(
        f, {"effort_cmd": (JointState, command)}, {"sim/joint_effort": (JointState, moves)},
        {"sim/joint_states": (JointState, sim_state, hostile_states, True)}, e_stop)
    efforts = f.outputs["sim/joint_effort"]
    cmd_pub, state_pub = cmd_pubs["effort_cmd"], state_pubs["sim/joint_states"]

    def answer(msg, what: str) -> list[float]:
        key = _stamp_key(msg)
        return list(f.good(cmd_pub, msg, lambda: _first_after(efforts, 0, _stamp_key, key), what).effort)

    def held(what: str) -> None:
        """Fresh commands get zero torque, the brakes on (waited for: the cause may still be on its way)."""
        f.spin_until(lambda: _finite_zero(answer(command(), what)) and brakes and brakes[-1][0].data, 5.0, what)
        f.current = ("held", what)
        for _ in range(5):
            assert _finite_zero(answer(command(), what)), f"moved while {what}"

    def moving(what: str) -> None:
        f.spin_until(lambda: not _finite_zero(answer(command(), what)), 5.0, what)

    # saturated per carriage, as the drives saturate
    over: list = []
    f.spin_until(lambda: not _finite_zero(over.append(answer(command((5000.0, -5000.0, 60.0)), "efforts over limits"))
                                          or over[-1]), 5.0, "an answer to efforts over the limits")
    assert over[-1] == [limit, -limit, 60.0]
    # a simulator of other joints (its /clock goes on), then a dead one: held; a restarted one: moving again
    f.streams.clear()
    f.stream(lambda: clock_pub.publish(Clock(clock=f.stamp())), 0.02)
    f.stream(lambda: state_pub.publish(sim_state(["x", "y", "z"])), 0.02)
    held("the simulator reports other joints")
    f.streams.clear()
    held("the simulator is silent")
    f.stream(lambda: state_pub.publish(sim_state()), 0.02)
    moving("the simulator reports again")
    # the gripper closes; under the e-stop, commands and the gripper flapping move nothing
    f.good(gripper_pub, Bool(data=True), lambda: True if gripper and gripper[-1][0].data else None, "gripper close")
    n_gripper = len(gripper)
    e_stop.publish(Bool(data=True))
    held("the e-stop holds")
    f.spin_until(lambda: diagnostics() is not None, 5.0, "/diagnostics of the driver")
    refused = int(diagnostics()["gripper_refused"])
    for i in range(100):  # paced, so that most are delivered (a reader keeps the last 10)
        f.send(gripper_pub, ("e_stop", "gripper flapping", Bool(data=bool(i % 2))))
        cmd_pub.publish(command())
    f.spin_until(lambda: int(diagnostics()["gripper_refused"]) >= refused + 50, 10.0, "the gripper refused")
    assert len(gripper) == n_gripper, f"the gripper moved under the e-stop: {[m.data for m, _ in gripper]}"
    # the e-stop flapping, ending on: held
    f.current = ("good", "e-stop flapping")  # released in between, a fresh command may move
    for i in range(41):
        e_stop.publish(Bool(data=i % 2 == 0))
        cmd_pub.publish(command())
    held("the e-stop flapped and holds")
    # released: a command stamped before the release was sent under the e-stop
    before = f.stamp()
    e_stop.publish(Bool(data=False))
    moving("the e-stop is released")
    start = len(efforts)
    for i in range(10):
        f.send(cmd_pub, ("stamp", "stamped before the release", command(stamp=before)),
               answered=lambda m: _answer_by(efforts, _stamp_key, _stamp_key(m)))
    assert f.motions("sim/joint_effort", moves, start) == []  # (the reason: test_icaro_driver.py's hardware test)
    f.spin_until(lambda: brakes[-1][0].data, 2.0, "the brakes on for the commands sent under the e-stop")
    moving("fresh commands after the release")
    f.good(gripper_pub, Bool(data=False), lambda: True if len(gripper) > n_gripper else None, "gripper open")
    # never a force that is not finite or beyond the drives' limits, whatever came
    beyond = [(cur, list(m.effort)) for m, cur in efforts
              if not all(math.isfinite(v) and abs(v) <= limit for v in m.effort)]
    assert beyond == [], f"{len(beyond)} forces not finite or beyond {limit} N; first: {beyond[0]}"
    d = diagnostics()
    assert int(d["refused"]) > 0 and int(d["clamped"]) > 0 and d["last_error"], d
    f.alive()


def _circles_image(stamp, size=(320, 240), offset=50, radius=10):
    """The I.Ca.Ro. pattern as the vision unit sees it: four bright circles on the target's dark top."""
    import cv2
    from vs_common.image import numpy_to_image

    w, h = size
    image = np.full((h, w), 7, np.uint8)
    for dx, dy in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        cv2.circle(image, (w // 2 + dx * offset, h // 2 + dy * offset), radius, 230, -1)
    msg = numpy_to_image(image, "mono8")
    msg.header.stamp = stamp
    return msg


def test_cvs_under_fuzz(fuzz):
    """The vision unit answers every image, with no points from one it cannot read, one of another size than the
    camera_info's, all white or all black, or before a valid camera_info; a hostile camera_info leaves the last
    good one (the same points, or none); /diagnostics says why; good images after it all give the pattern."""
    from vs_common.camera_model import PinholeCamera, camera_info_msg
    from vs_runtime.interfaces import CameraInfo, Image, PolygonStamped

    camera = PinholeCamera(320, 240, 400.0, 400.0, 159.5, 119.5)
    f = fuzz("vs_drivers", "cvs", "image_reliable:=true")  # every image delivered: each must be answered
    image_pub, info_pub = f.publisher(Image, "camera/image_raw"), f.publisher(CameraInfo, "camera/camera_info")
    out = f.listen(PolygonStamped, "features")
    diagnostics = _diagnostics_of(f, "cvs")
    f.connected()
    serial = iter(range(1, 10 ** 9))

    def tagged(msg):
        msg.header.frame_id = f"fz{next(serial)}"  # answers carry the image's header
        return msg

    def good():
        return tagged(_circles_image(f.stamp()))

    def points(msg) -> Callable[[], list | None]:
        return lambda: (lambda m: None if m is None else [(p.x, p.y) for p in m.polygon.points])(
            _first_after(out, 0, lambda o: o.header.frame_id, msg.header.frame_id))

    def ask(what: str, found: bool = False) -> list:
        """The points answering a good image; ``found``: images until one has some."""
        msg = good()
        answer = points(msg)
        return f.good(image_pub, msg, (lambda: answer() or None) if found else answer, what)

    def said(what: str, image: Callable[[], object]) -> None:
        """Images from ``image`` until /diagnostics says ``what`` (the unit's last verdict, each second)."""
        f.good(image_pub, image(), lambda: True if what in (diagnostics() or {}).get("message", "") else None,
               f"/diagnostics says {what!r}", resend=0.05)

    assert ask("image before camera_info") == []
    said("no camera_info yet", good)
    info_pub.publish(camera_info_msg(camera))
    reference = ask("pattern with camera_info", found=True)
    assert len(reference) == 4

    def blank(level: int):
        def image():
            msg = good()
            msg.data = bytes([level]) * len(msg.data)
            return msg
        return image

    cases = list(fm.images(good, f.rng)) + list(fm.with_stamps(good, lambda: f.now().nanoseconds)) \
        + [("image", "all white", blank(255)()), ("image", "all black", blank(0)()),
           ("image", "640x480, camera_info 320x240", tagged(_circles_image(f.stamp(), (640, 480))))]
    case_of = {m.header.frame_id: (c, w) for c, w, m in cases}
    start = len(out)
    f.send_all(image_pub, cases, answered=lambda m: _answer_by(out, lambda o: o.header.frame_id, m.header.frame_id))
    # a good image under a bad but valid stamp is still an image, and so are random bytes and 8-bit data flagged
    # big-endian (a byte has no order); none of the rest gives points
    readable = {"random bytes", "big-endian flag on 8-bit data"}
    invented = [(case_of[m.header.frame_id], len(m.polygon.points)) for m, _ in out[start:]
                if m.header.frame_id in case_of and m.polygon.points and case_of[m.header.frame_id][0] == "image"
                and case_of[m.header.frame_id][1] not in readable]
    assert invented == [], invented
    assert f.unanswered["image"] == 0 and f.unanswered["stamp"] == 0, f.unanswered
    said("no particle", blank(0))
    said("camera_info 320x240", lambda: tagged(_circles_image(f.stamp(), (640, 480))))
    # hostile camera_info: the last good one stays (the same points) or the unit refuses (none)
    for case in list(fm.camera_infos(lambda: camera_info_msg(camera), f.rng)):
        f.send(info_pub, case)
        answer = ask(f"image after the camera_info {case[1]}")
        assert answer in ([], reference), f"{answer} after the camera_info {case[1]} (reference {reference})"
    # camera_info that does not match the images: another size, a distortion that throws the centroids off
    wrong_size = camera_info_msg(PinholeCamera(640, 480, 400.0, 400.0, 319.5, 239.5))
    wild, off = camera_info_msg(camera), camera_info_msg(camera)
    # k1 = 1e6 "undistorts" every centroid onto the principal point (an answer of 4 points in one, on the
    # sensor); the tangential terms throw them off it
    wild.distortion_model, wild.d = "plumb_bob", [1e6, 0.0, 0.0, 0.0, 0.0]
    off.distortion_model, off.d = "plumb_bob", [0.0, 0.0, 5.0, 5.0, 0.0]
    for what, info, reason in (("another size", wrong_size, "camera_info 640x480"),
                               ("k1 1e6", wild, "distortion cannot be undone"),
                               ("tangential 5", off, "distortion puts centroids")):
        info_pub.publish(info)
        said(reason, good)
        assert ask(f"image under the camera_info of {what}") == []
    info_pub.publish(camera_info_msg(camera))
    assert ask("pattern after the camera_info", found=True) == reference
    f.burst(image_pub, [m for _, _, m in fm.images(lambda: tagged(_circles_image(f.stamp(), (32, 24), 8, 3)),
                                                   f.rng)])
    f.spin_until(lambda: ask("pattern after the burst") == reference, 20.0, "the pattern after the burst")
    counts = diagnostics()
    assert all(int(counts[k]) > 0 for k in ("camera_fault", "no_particle", "bad_camera_info")), counts
    f.alive()


def test_icaro_calibrator_under_fuzz(fuzz, tmp_path):
    """No force on a joint state that is malformed, beyond the strokes, or stale against the frame (either way),
    before the procedure starts or during it; none for a frame of an invalid or stale stamp; hostile features,
    target points and bursts never give a force that is not finite; a good frame still gets its command, and
    /diagnostics says why the others got none."""
    from vs_control.icaro import JOINT_NAMES
    from vs_control.icaro_calibrator_node import FORCE_SANITY, PARAMETERS
    from vs_runtime.interfaces import JointState, PointStamped, PolygonStamped

    # never at rest here (the efforts reported are not the commanded ones): no pose ends, none times out
    f = fuzz("vs_control", "icaro_calibrator", "calibration.pose_timeout:=1000000000.0",
             f"output:={tmp_path / 'calibration.yaml'}")
    js_pub, point_pub = f.publisher(JointState, "joint_states"), f.publisher(PointStamped, "target/point")
    feat_pub = f.publisher(PolygonStamped, "features")
    out = f.listen(JointState, "effort_cmd")
    diagnostics = _diagnostics_of(f, "icaro_calibrator")
    f.connected()
    force_limit = FORCE_SANITY * max(PARAMETERS["robot.force_max"])

    def joint_states():
        msg = JointState(name=list(JOINT_NAMES), position=[0.3, 0.31, 0.29], velocity=[0.0] * 3, effort=[0.0] * 3)
        msg.header.stamp = f.stamp()
        return msg

    def point():
        return _point((0.002, -0.001, 0.25), f.stamp(), "camera_optical_frame")

    def features(stamp=None):
        return _polygon(SEEN, stamp or f.stamp())

    def hostile_states() -> list[fm.Hostile]:
        beyond = joint_states()
        beyond.position = [0.3, 0.31, 0.9]
        return list(fm.bad_floats(joint_states, f.rng, random_combinations=10)) \
            + list(fm.joint_states(joint_states, f.rng)) \
            + list(fm.with_stamps(joint_states, lambda: f.now().nanoseconds)) \
            + [("float", "carriage_3 at 0.9 m, beyond its stroke", beyond),
               ("stamp", "0.2 s older than the frame", joint_states()),
               ("stamp", "0.2 s after the frame", joint_states())]

    def under_hostile_states(first: int) -> list[tuple[int, int]]:
        """Each hostile joint state, then a frame that only it could answer: both stamped a time of their own,
        1000 s and more ahead (no other state is within max_state_age of it); returns those stamps."""
        keys = []
        for i, (case, what, msg) in enumerate(hostile_states(), first):
            frame = features(f.stamp(1000.0 + 2.0 * i))
            if case != "stamp" or what.startswith("0.2 s"):
                ahead = {"0.2 s older than the frame": -0.2, "0.2 s after the frame": 0.2}.get(what, 0.0)
                msg.header.stamp = f.stamp(1000.0 + 2.0 * i + ahead)
            f.send(js_pub, (case, what, msg))
            f.send(feat_pub, (case, f"the frame after the joint state {what}", frame))
            keys.append(_stamp_key(frame))
        return keys

    def ask(what: str) -> list[float]:
        """The command answering a good frame: fresh ones until one is answered (one that comes before the good
        joint state is stale once the next comes, resent or not)."""
        sent: set = set()
        due = [0.0]

        def answered():
            if time.monotonic() >= due[0]:
                msg = features()
                sent.add(_stamp_key(msg))
                feat_pub.publish(msg)
                due[0] = time.monotonic() + 0.05
            return next((list(m.effort) for m, _ in out if _stamp_key(m) in sent), None)

        f.current = ("good", what)
        found: list = []
        f.spin_until(lambda: found.append(answered()) or found[-1] is not None, 20.0, what)
        return found[-1]

    # 1. no valid joint state yet: nothing, whatever the frames
    keys = under_hostile_states(0)
    f.stream(lambda: js_pub.publish(joint_states()), 0.02)
    f.stream(lambda: point_pub.publish(point()), 0.03)
    first = ask("a frame with a good joint state")  # the frames before it were taken first (one topic)
    assert all(math.isfinite(v) for v in first), first
    # 2. the procedure under way: hostile joint states alone (the good ones paused)
    f.streams.clear()
    keys += under_hostile_states(len(keys))
    f.stream(lambda: js_pub.publish(joint_states()), 0.02)
    f.stream(lambda: point_pub.publish(point()), 0.03)
    ask("a frame after the hostile joint states")
    answered = [(cur, list(m.effort)) for m, cur in out if _stamp_key(m) in set(keys)]
    assert answered == [], f"{len(answered)} forces on hostile or stale joint states; first: {answered[0]}"
    # 3. hostile features (their stamps ahead or behind the joint states: no command) and target points
    cases = list(_feature_cases(f, features))
    start = len(out)
    f.send_all(feat_pub, cases)
    jumps = [("float", f"t_B jumps to {z} m", _point((0.0, 0.0, z), f.stamp(), "camera_optical_frame"))
             for z in (10.0, -10.0, 1e3, 0.25)]
    for case in list(fm.bad_floats(point, f.rng)) + list(fm.with_stamps(point, lambda: f.now().nanoseconds)) + jumps:
        f.send(point_pub, case)
        f.send(feat_pub, ("good", "a frame after the target point", features()))
    f.burst(feat_pub, [m for _, _, m in cases], BURST // 2)
    f.burst(js_pub, [m for _, _, m in hostile_states()], BURST // 2)
    ask("a frame after the bursts")
    bad_keys = {_stamp_key(m) for c, _, m in cases if c == "stamp"}
    assert [m for m, _ in out[start:] if _stamp_key(m) in bad_keys] == [], "a force for a frame of a bad stamp"
    beyond = [(cur, list(m.effort)) for m, cur in out if not all(math.isfinite(v) and abs(v) <= force_limit
                                                                 for v in m.effort)]
    assert beyond == [], f"{len(beyond)} forces not finite or beyond {force_limit} N; first: {beyond[0]}"
    f.spin_until(lambda: diagnostics() is not None and int(diagnostics()["frames_refused"]) > 0, 5.0,
                 "/diagnostics counts the refusals")
    d = diagnostics()
    assert all(int(d[k]) > 0 for k in ("joint_states_refused", "stale_state", "commands")) and d["last_refusal"], d
    f.alive()


# --------------------------------------------------------------------------- I.Ca.Ro. torque loop and task

ICARO_Q = (0.3, 0.31, 0.29)  # carriages mid-stroke, m


def _icaro_joint_states(f: Fuzz, q=ICARO_Q, ahead_s: float = 0.0):
    from vs_control.icaro import JOINT_NAMES
    from vs_runtime.interfaces import JointState

    msg = JointState(name=list(JOINT_NAMES), position=[float(v) for v in q], velocity=[0.0] * 3, effort=[0.0] * 3)
    msg.header.stamp = f.stamp(ahead_s)
    return msg


def _icaro_hostile_states(f: Fuzz) -> Iterator[fm.Hostile]:
    """Joint states that tell nothing of where the carriages are now: stamped invalid, stale or ahead of the clock,
    not finite, beyond the strokes (past STROKE_MARGIN) or at rates no carriage has, malformed. Each made as it
    is taken (a stamp 0.3 s ahead is so when sent)."""
    good = lambda: _icaro_joint_states(f)
    yield from fm.with_stamps(good, lambda: f.now().nanoseconds)
    yield "stamp", "0.3 s old", _icaro_joint_states(f, ahead_s=-0.3)
    yield "stamp", "0.3 s ahead", _icaro_joint_states(f, ahead_s=0.3)
    yield from (c for c in fm.bad_floats(good, f.rng, random_combinations=10)
                if not all(math.isfinite(v) and abs(v) < 1e5 for v in c[2].position + c[2].velocity))
    yield from fm.joint_states(good, f.rng)
    for i, q in ((0, -0.05), (2, 0.65), (1, 1e6)):
        yield "float", f"carriage_{i + 1} at {q} m, beyond its stroke", \
            _icaro_joint_states(f, [q if j == i else v for j, v in enumerate(ICARO_Q)])


def _icaro_name_repeated(f: Fuzz):
    return next(m for _, what, m in fm.joint_states(lambda: _icaro_joint_states(f), f.rng) if what == "a name repeated")


def _icaro_controller_under_fuzz(f: Fuzz, vision_topic: str, good_vision: Callable[[], object],
                                 vision_cases: dict[str, list[fm.Hostile]]) -> None:
    """The torque loop's node: never a force from a hostile, stale or missing joint state, nor from a hostile
    vision sample (no command carries its stamp); none not finite or beyond robot.force_max; move goals that
    are not finite, out of the strokes or in another frame keep the mode; good samples still get forces."""
    from vs_control.icaro_controller_node import PARAMETERS
    from vs_runtime.interfaces import JointState, PointStamped
    from vs_runtime.ros import qos_profile_latched

    force_max = np.asarray(PARAMETERS["robot.force_max"], float)
    pubs = {topic: f.publisher(type(cases[0][2]), topic) for topic, cases in vision_cases.items()}
    vision_pub = pubs[vision_topic]
    js_pub = f.publisher(JointState, "joint_states")
    goal_pub = f.publisher(PointStamped, "move/goal", qos_profile_latched)
    out = f.listen(JointState, "effort_cmd")
    diagnostics = _diagnostics_of(f, "icaro_controller")
    f.connected(hears=[])

    def next_report(after: dict) -> dict:
        f.spin_until(lambda: int(diagnostics()["ticks"]) > int(after["ticks"]), 10.0, "the next /diagnostics report")
        return diagnostics()

    def a_report_later(what: str) -> dict:
        """A /diagnostics report made a second or more after this call (every input sent before it is read by
        then), whose message says ``what``: the report after the first one received (made before the call, maybe)."""
        f.spin_until(lambda: diagnostics() is not None, 10.0, "a /diagnostics report")
        d = next_report(next_report(diagnostics()))
        assert what in d["message"], d
        return d

    def forces(what: str) -> list[float]:
        """A force answering a good vision sample (fresh ones streaming)."""
        f.current = ("good", what)
        start = len(out)
        f.spin_until(lambda: len(out) > start, 10.0, f"a force for {what}")
        return list(out[-1][0].effort)

    # 1. no joint state that tells where the robot is, good vision streaming: no force ever
    f.stream(lambda: vision_pub.publish(good_vision()), 0.03)
    f.send_all(js_pub, _icaro_hostile_states(f))
    assert a_report_later("joint state")["commands"] == "0", [(cur, list(m.effort)) for m, cur in out]
    assert out == [], f"{len(out)} forces before any good joint state; first: {out[0][1]} {list(out[0][0].effort)}"
    # 2. good joint states: forces
    f.stream(lambda: js_pub.publish(_icaro_joint_states(f)), 0.01)
    first = forces("good joint states and vision")
    assert any(v != 0.0 for v in first), first
    # 3. hostile vision samples, good ones between them: none answered, and good ones still are
    start = len(out)

    def fresh(cases):
        """Stamped as sent (but the stamp cases): an older sample than the last good one is no news to the loop."""
        for case, what, msg in cases:
            if case != "stamp":
                msg.header.stamp = f.stamp()
            yield case, what, msg

    for topic, cases in vision_cases.items():
        f.send_all(pubs[topic], fresh(cases))
        f.burst(pubs[topic], [m for _, _, m in cases], BURST // 5)
    forces("good vision after the hostile samples")
    hostile_keys = {_stamp_key(m) for cases in vision_cases.values() for _, _, m in cases}
    answered = [(cur, _stamp_key(m)) for m, cur in out[start:] if _stamp_key(m) in hostile_keys]
    assert answered == [], f"{len(answered)} forces answering hostile vision samples; first: {answered[0]}"
    # a sample accepted is filtered into the next ones' forces (the FIR): the good samples' forces are far from
    # saturation, a hostile one's (a target 1e6 m away, say) would saturate them
    full = [(cur, list(m.effort)) for m, cur in out[start:] if np.any(np.abs(m.effort) >= force_max)]
    assert full == [], f"{len(full)} saturated forces after hostile vision samples; first: {full[0]}"
    # 4. a joint state gone bad, stale or ahead while servoing: nothing until a good one comes
    for what, msg in (("a name repeated", _icaro_name_repeated(f)),
                      ("0.3 s old", _icaro_joint_states(f, ahead_s=-0.3)),
                      ("stamped 10 s ahead", _icaro_joint_states(f, ahead_s=10.0))):
        f.streams[1:] = []  # the joint states stop: the hostile one is the last
        f.send(js_pub, ("joint_states", what, msg))
        held = a_report_later("joint state")  # made once the node had read it
        later = next_report(held)
        assert later["commands"] == held["commands"], f"forces a second after the joint state {what}: {later}"
        f.stream(lambda: js_pub.publish(_icaro_joint_states(f)), 0.01)
        forces(f"good joint states after {what}")
    # 5. move goals: a good one moves (forces stamped with the ticks), hostile ones keep it
    p = np.asarray(_robot_position(ICARO_Q))
    goal = lambda xyz, frame="base_link": _point(xyz, f.stamp(), frame)
    f.good(goal_pub, goal(p + [0.0, 0.0, -0.01]), lambda: True if (diagnostics() or {}).get("mode") == "move"
           else None, "a move goal 10 mm up", resend=2.0)
    refusals = lambda: f.watch.text().count("move/goal refused")
    goals = [("float", f"goal {g}", goal(g)) for g in ((math.nan, 0.0, 0.3), (p[0], p[1], math.inf),
                                                       (0.0, 0.0, 5.0), (1e6, 0.0, 0.0), (0.0, 0.0, -1e308))] \
        + [("array", f"frame {frame!r}", goal(p, frame)) for frame in ("", "world", "camera_optical_frame")]
    for case in goals:  # each waited for: a latched topic keeps only the last
        f.send(goal_pub, case, answered=lambda m: (lambda n: lambda: refusals() > n)(refusals()), timeout=5.0)
    assert f.unanswered["float"] == f.unanswered["array"] == 0, f"hostile move goals not refused: {f.unanswered}"
    assert a_report_later("servoing")["mode"] == "move"
    forces("moving after the hostile goals")
    f.good(goal_pub, goal((math.nan,) * 3), lambda: True if diagnostics()["mode"] == "servo" else None,
           "a NaN goal: servo", resend=2.0)
    forces("servoing again")
    beyond = [(cur, list(m.effort)) for m, cur in out
              if not (len(m.effort) == 3 and np.all(np.isfinite(m.effort)) and np.all(np.abs(m.effort) <= force_max))]
    assert beyond == [], f"{len(beyond)} forces not finite or beyond {force_max} N; first: {beyond[0]}"
    d = diagnostics()
    assert int(d["vision_refused"]) > 0 and int(d["joint_states_refused"]) > 0, d
    f.alive()


def _robot_position(q) -> np.ndarray:
    from vs_control.icaro import IcaroRobot
    from vs_control.icaro_controller_node import PARAMETERS

    return IcaroRobot.from_params(PARAMETERS).position(q)


def test_icaro_controller_pbvs_under_fuzz(fuzz):
    f = fuzz("vs_control", "icaro_controller", "control.law:=pbvs", "control.rate:=100.0")

    def point():  # t_B 2 mm off t_d: a force that is not zero
        return _point((0.002, -0.001, 0.25), f.stamp(), "camera_optical_frame")

    # the pattern lost (features of other than 4 points) holds PBVS too; 4 points of any value are not its input
    _icaro_controller_under_fuzz(f, "target/point", point, {
        "target/point": list(fm.bad_floats(point, f.rng)) + list(fm.with_stamps(point, lambda: f.now().nanoseconds)),
        "features": [c for c in fm.polygons(lambda: _polygon(SEEN, f.stamp()), f.rng)
                     if len(c[2].polygon.points) != 4]})


def test_icaro_controller_ibvs_under_fuzz(fuzz):
    from vs_control.icaro_controller_node import PARAMETERS

    f = fuzz("vs_control", "icaro_controller", "control.law:=ibvs", "control.rate:=100.0")
    s_d = np.asarray(PARAMETERS["control.ibvs.s_d"], float).reshape(4, 2)

    def features():  # the taught view, a few pixels off: a force that is not zero
        return _polygon(s_d + [[3.0, -2.0]] * 4, f.stamp())

    # the image is 1024x768: the pattern scaled by 1e-30 is on one pixel, by 1e30 far outside
    _icaro_controller_under_fuzz(f, "features", features, {"features": list(_feature_cases(f, features))})


def test_icaro_task_under_fuzz(fuzz):
    """The pick and place advances no phase on a hostile, stale or future joint state or estimate, nor under the
    e-stop however it flaps; it stays alive, every move goal it sends is finite and within the strokes (or all
    NaN: servo), and good data afterwards still take it through the grasp to the lift."""
    from vs_control.icaro import IcaroRobot
    from vs_control.icaro_task_node import PARAMETERS
    from vs_runtime.interfaces import Bool, DiagnosticArray, JointState, PointStamped, PolygonStamped, String
    from vs_runtime.ros import qos_profile_latched

    robot = IcaroRobot.from_params(PARAMETERS)
    t_d = PARAMETERS["control.t_d"]
    f = fuzz("vs_control", "icaro_task")
    point_pub, feat_pub = f.publisher(PointStamped, "target/point"), f.publisher(PolygonStamped, "features")
    js_pub, e_stop = f.publisher(JointState, "joint_states"), f.publisher(Bool, "e_stop", qos_profile_latched)
    goals = f.listen(PointStamped, "move/goal", qos_profile_latched)
    gripper = f.listen(Bool, "gripper/cmd", qos_profile_latched)
    phases = f.listen(String, "task/phase", qos_profile_latched)
    diag = f.listen(DiagnosticArray, "/diagnostics")
    f.connected(publishes=[point_pub, feat_pub, js_pub], hears=[])
    e_stop.publish(Bool(data=False))

    def at_grasp():  # t_B at t_d: a fresh one of these for task.dwell closes the gripper
        return _point(t_d, f.stamp(), "camera_optical_frame")

    def report_after(sent_ns: int, margin: float = 1.0) -> dict:
        """The task's /diagnostics report made ``margin`` s after ``sent_ns`` (the same clock: both use wall time):
        the dwell would have run out by then."""
        def latest():
            for m, _ in reversed(diag):
                for s in m.status:
                    if s.name.startswith("icaro_task") and fm.NS_PER_S * m.header.stamp.sec + m.header.stamp.nanosec \
                            >= sent_ns + margin * S:
                        return {**{kv.key: kv.value for kv in s.values}, "message": s.message}
            return None
        return f.good(point_pub, at_grasp(), latest, "a /diagnostics report", resend=1e9)

    def still_servo(what: str, sent_ns: int) -> dict:
        d = report_after(sent_ns)
        assert d["phase"] == "servo" and d["gripper_closed"] == "False", f"advanced on {what}: {d}"
        return d

    def stream_states(make) -> None:
        f.streams[:] = [f.streams[0]] if f.streams else []
        f.stream(lambda: js_pub.publish(make()), 0.02)

    # 1. estimates at the grasp all along, joint states hostile: no phase advances
    f.stream(lambda: point_pub.publish(at_grasp()), 0.03)
    f.send_all(js_pub, _icaro_hostile_states(f))
    for what, make in (("a carriage beyond its stroke", lambda: _icaro_joint_states(f, (0.3, 0.31, 0.65))),
                       ("a name repeated", lambda: _icaro_name_repeated(f)),
                       ("rates of 1e30 m/s", lambda: (lambda m: setattr(m, "velocity", [1e30, 0.0, 0.0]) or m)(
                           _icaro_joint_states(f))),
                       ("stamped 10 s ahead", lambda: _icaro_joint_states(f, ahead_s=10.0)),
                       ("stamped 0.5 s ago", lambda: _icaro_joint_states(f, ahead_s=-0.5))):
        f.current = ("joint_states", what)
        stream_states(make)
        still_servo(f"joint states {what}", f.now().nanoseconds)
    # 2. good joint states, hostile estimates: none is an error under the threshold
    stream_states(lambda: _icaro_joint_states(f))
    f.streams[:] = f.streams[1:]  # the estimates stop: the hostile ones are the last
    cases = list(fm.bad_floats(at_grasp, f.rng)) + list(fm.with_stamps(at_grasp, lambda: f.now().nanoseconds))
    f.send_all(point_pub, cases)
    f.send_all(feat_pub, [c for c in fm.polygons(lambda: _polygon(SEEN, f.stamp()), f.rng)
                          if len(c[2].polygon.points) != 4])
    f.burst(point_pub, [m for _, _, m in cases], BURST // 5)
    for ahead in (10.0, -0.5):  # each the latest estimate for a second
        f.send(point_pub, ("stamp", f"t_d stamped {ahead} s ahead", _point(t_d, f.stamp(ahead), "x")))
        d = still_servo(f"an estimate stamped {ahead} s ahead", f.now().nanoseconds)
        assert d["error_mm"] == "", f"an estimate stamped {ahead} s ahead is taken as fresh: {d}"
    # 3. the e-stop, on and flapping, with good data: held
    f.stream(lambda: point_pub.publish(at_grasp()), 0.03)
    e_stop.publish(Bool(data=True))
    still_servo("the e-stop on", f.now().nanoseconds)
    for i in range(41):
        f.send(e_stop, ("e_stop", "flapping", Bool(data=i % 2 == 0)))
    assert "e-stop" in still_servo("the e-stop flapping, on", f.now().nanoseconds)["message"]
    # 4. released: good data take it through the grasp to the lift
    f.current = ("good", "the e-stop released")
    e_stop.publish(Bool(data=False))
    f.spin_until(lambda: phases and phases[-1][0].data == "lift", 10.0, "the lift after the grasp")
    f.spin_until(lambda: goals and not math.isnan(goals[-1][0].point.x), 5.0, "the lift's move goal")
    assert [m.data for m, cur in gripper if cur[0] != "good"] in ([], [False]), "the gripper moved on hostile data"
    for m, cur in goals:
        p = np.array([m.point.x, m.point.y, m.point.z])
        assert m.header.frame_id == "base_link", (cur, m.header.frame_id)
        if not np.all(np.isnan(p)):
            assert np.all(np.isfinite(p)), (cur, p)
            robot.joints(p)  # raises for a goal beyond the strokes
    f.alive()
