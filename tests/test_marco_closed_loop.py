"""MARCO closed loop in simulation: sim, detector, IBVS, J+ kinematics and driver as separate processes."""
from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from marco_helpers import NS, latched_bool_publisher, marco_graph, run_summary, wait_sim_time
from report_render import check_report

pytestmark = pytest.mark.graph

GAIN = 0.5
LIMITS = {"v": 0.5, "w": 1.0, "pan": np.radians(80), "tilt": np.radians(50)}


def _load(bag):
    from vs_tools.bag_analysis import load_servo_log

    return load_servo_log(bag, NS)


def _decay_rate(t: np.ndarray, err: np.ndarray) -> float:
    """Rate of exp(-rate t) fitted where the error is between 60% and 5% of its start."""
    sel = (err < 0.6 * err[0]) & (err > 0.05 * err[0])
    assert sel.sum() >= 10, f"too few samples in the decay window: {sel.sum()}"
    slope, _ = np.polyfit(t[sel], np.log(err[sel]), 1)
    return -slope


@pytest.mark.parametrize("start", [
    {"x": -0.35, "y": 0.06, "theta": 0.08, "pan": -0.05, "tilt": 0.04},   # behind and aside
    {"x": -0.2, "y": -0.08, "theta": -0.1, "pan": 0.12, "tilt": -0.06},   # base, pan and tilt all off
    {"x": -0.1, "y": 0.1, "theta": 0.3, "pan": -0.55, "tilt": 0.03},      # large pan error (31 deg)
], ids=["behind", "all_joints", "large_pan"])
def test_converges_exponentially_within_limits(tmp_path, monkeypatch, start):
    with marco_graph(tmp_path, monkeypatch, duration=240.0, **start) as (launcher, node, bag):
        wait_sim_time(node, 16.0, timeout=220)
        t_stop = node.sim_time
        launcher.request_stop()
    log = _load(bag)
    assert len(log.t) > 100, launcher.log_text[-3000:]
    assert len(log.lost_t) == 0, f"pattern lost at {log.lost_t[:5]}"
    # the steady state: each point's error averaged over the last second before the stop (single frames
    # jitter by the detector's noise, a few tenths of a pixel; frames after it come from a graph shutting down)
    final = log.error[(log.t > t_stop - 1.0) & (log.t <= t_stop)].mean(axis=0)
    assert final.max() < 1.0, (f"final per-point error {final.max():.3f} px (start {log.error_norm[0]:.1f} px); "
                               + run_summary(log, launcher.log_text))
    rate = _decay_rate(log.t, log.error_norm)
    # J+ of a 4-joint robot does not realise every 6-D twist and speeds saturate early: about, not exactly, lambda
    assert 0.5 * GAIN < rate < 2.0 * GAIN, f"error decays at {rate:.3f} 1/s, gain {GAIN}"
    assert np.abs(log.cmd[:, 0]).max() <= LIMITS["v"] + 1e-9
    assert np.abs(log.cmd[:, 1]).max() <= LIMITS["w"] + 1e-9
    assert np.abs(log.head[:, 0]).max() <= LIMITS["pan"] + 1e-9
    assert np.abs(log.head[:, 1]).max() <= LIMITS["tilt"] + 1e-9
    if start["x"] == -0.35:  # one run is enough to check that the report is made from the recording
        from vs_tools import report

        assert report.main(str(bag), str(tmp_path / "report")) == 0
        page = (tmp_path / "report" / "index.html").read_text()
        for fig in ("fig5_image_trajectory", "fig6_workspace_trajectory", "fig7_velocities", "fig8_feature_errors"):
            assert (tmp_path / "report" / f"{fig}.png").stat().st_size > 10_000 and f"{fig}.png" in page
        check_report(tmp_path / "report" / "index.html")


def test_the_seeds_two_stage_law_stalls_short_of_the_goal(tmp_path, monkeypatch):
    """T = -lambda L+ e then J+ T (seed section 4) settles short of the goal in the simulated graph.

    J+ L+ answers the error components the 4-joint robot cannot realise about 100x more strongly
    than (L J)+ does (singular values 0.057 against 0.00056 at the goal): a bias of a twentieth of
    a pixel in the measured centres, which real images always have, then holds the robot where the
    realisable error balances it, here 5 px off (the vertical shift that only the tilt corrects). The
    composite law converges from the same start (test above); bench/bench_marco_gain.py shows the
    same with image noise in the kinematic model.
    """
    start = {"x": -0.35, "y": 0.06, "theta": 0.08, "pan": -0.05, "tilt": 0.04}
    with marco_graph(tmp_path, monkeypatch, duration=240.0, law="two_stage", **start) as (launcher, node, bag):
        wait_sim_time(node, 16.0, timeout=220)
        t_stop = node.sim_time
        launcher.request_stop()
    log = _load(bag)
    final = log.error[(log.t > t_stop - 1.0) & (log.t <= t_stop)]
    assert final.min() > 2.0, f"the two-stage law reached {final.min():.2f} px: no equilibrium short of the goal?"
    earlier = log.error[(log.t > t_stop - 5.0) & (log.t < t_stop - 4.0)]
    # stalled: over the last 4 s the error has not even decayed by 20% (at lambda = 0.5 it would shrink 7x)
    assert final.mean() > 0.8 * earlier.mean(), f"error still falling: {earlier.mean():.2f} -> {final.mean():.2f} px"


def test_pattern_out_of_view_robot_stays_stopped(tmp_path, monkeypatch):
    """Turned 40 deg away, the target is partly out of the image: null commands, no motion, no crash."""
    # 8 s, of which the bag may miss the first few: its recorder matched the features 2.3 and 3.2 s of simulated
    # time late in two loaded CI runs (the simulator waits for the graph's readers, not for the recorder's)
    with marco_graph(tmp_path, monkeypatch, duration=120.0, x=-0.2, theta=0.7, pan=0.0) as (launcher, node, bag):
        wait_sim_time(node, 8.0, timeout=100)
        launcher.request_stop()
    assert not launcher.failed, launcher.log_text[-3000:]
    log = _load(bag)
    assert len(log.t) == 0 and len(log.lost_t) > 50
    assert np.all(log.cmd == 0.0) and np.all(log.head == 0.0)
    assert np.ptp(log.base_xyz, axis=0).max() < 1e-9, "the base moved"
    assert np.ptp(log.camera_xyz, axis=0).max() < 1e-9, "the camera moved"


def test_lost_pattern_null_command_then_resume_and_emergency_stop(tmp_path, monkeypatch):
    marks = {}
    with marco_graph(tmp_path, monkeypatch, duration=240.0, x=-0.45) as (launcher, node, bag):
        blackout = latched_bool_publisher(node, f"{NS}/sim/camera_blackout")
        e_stop = latched_bool_publisher(node, f"{NS}/e_stop")
        for when, name, action in ((2.0, "blackout", lambda: blackout(True)), (3.0, "light", lambda: blackout(False)),
                                   (4.0, "e_stop", lambda: e_stop(True)), (7.0, "release", lambda: e_stop(False))):
            wait_sim_time(node, when)
            marks[name] = node.sim_time  # the graph runs on while we act: take the time we acted at
            action()
        wait_sim_time(node, 9.0)
    log = _load(bag)
    from vs_tools.bag_analysis import read_topic

    # every frame without the pattern is answered by a zero command stamped with that frame
    lost = np.round(log.lost_t, 3)
    assert len(lost) >= 5, log.lost_t
    assert marks["blackout"] - 0.01 <= lost.min() and lost.max() <= marks["light"] + 0.5, (lost, marks)
    cmd_by_stamp = {round(t, 3): c for t, c in zip(log.cmd_t, log.cmd)}
    for t in lost:
        assert t in cmd_by_stamp, f"no command answered the lost frame at {t}"
        assert np.all(cmd_by_stamp[t] == 0.0), f"frame {t}: command {cmd_by_stamp[t]}"
    before = np.abs(log.cmd[(log.cmd_t > 1.0) & (log.cmd_t < marks["blackout"]), 0])
    after = np.abs(log.cmd[(log.cmd_t > lost.max() + 0.1) & (log.cmd_t < marks["e_stop"]), 0])
    assert before.max() > 0.01 and after.max() > 0.01, "servoing must run before and resume after the loss"
    # the emergency stop holds the robot still although the controller keeps commanding. Judged in the
    # order the recorder received things (its clock is the graph's): command stamps name the camera
    # frame they answer, and an answer to an older frame may legitimately arrive after the release.
    received = [(t / 1e9, m.twist.linear.x) for t, m in read_topic(bag, f"{NS}/sim/cmd_vel")]
    switches = {m.data: t / 1e9 for t, m in read_topic(bag, f"{NS}/e_stop")}
    on, off = switches[True], switches[False]
    assert on - marks["e_stop"] < 0.5, f"the e-stop took {on - marks['e_stop']:.3f} s to arrive"
    held = [v for t, v in received if on + 0.1 < t < off - 0.1]
    assert held and max(abs(v) for v in held) == 0.0, "commands reached the base during the emergency stop"
    assert np.abs(log.cmd[(log.cmd_t > on) & (log.cmd_t < off), 0]).max() > 0.01, "the controller kept commanding"
    base = log.base_xyz[(log.base_t > on + 2.0) & (log.base_t < off)]
    assert len(base) and np.ptp(base, axis=0).max() < 1e-6, "the base moved during the emergency stop"
    resumed = [v for t, v in received if t > off + 0.5]
    assert resumed and max(abs(v) for v in resumed) > 0.005, "servoing did not resume after the release"


def test_dead_controller_trips_the_driver_watchdog(tmp_path, monkeypatch):
    from vs_tools.bag_analysis import read_topic

    # the sim waits for each unanswered frame: briefly here, where nobody will answer until the watchdog
    with marco_graph(tmp_path, monkeypatch, duration=240.0, x=-0.45, lockstep_timeout=0.2) as (launcher, node, bag):
        label = f"{NS[1:]}/marco_kinematics"
        next(s for s in launcher.specs if s.name == "marco_kinematics").required = False
        wait_sim_time(node, 2.5)
        os.kill(launcher.procs[label].pid, signal.SIGKILL)
        wait_sim_time(node, 6.0)
        launcher.request_stop()
    assert "marco/pioneer_driver" not in launcher.failed, launcher.log_text[-3000:]
    # the driver's watchdog stops the robot; once in CI, under load, the driver heard no state for 1 s of wall
    # time just after the kill (cause not found), and its silence watch held the robot first: either stop
    # must come within the bound below, judged on simulated time
    stops = ("watchdog: no command for 0.5 s: stopping", "no state from the robot for 1.0 s of wall time: stopping")
    assert any(line in launcher.log_text for line in stops), launcher.log_text[-3000:]
    # judged by when the recorder (on the graph's clock) received them: the driver stamps the stops it
    # sends of its own accord with the last command's stamp, so that they answer no camera frame
    sim_cmds = [(t / 1e9, m.twist.linear.x) for t, m in read_topic(bag, f"{NS}/sim/cmd_vel")]
    moving = [t for t, v in sim_cmds if abs(v) > 1e-6]
    assert moving and moving[-1] > 1.5, "the robot was not moving before the kill"
    stopped_at = next(t for t, v in sim_cmds if t > moving[-1] and v == 0.0)
    assert stopped_at - moving[-1] <= 0.5 + 0.06, f"stop command {stopped_at - moving[-1]:.3f} s after the last one"
    odom = [(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, m.twist.twist.linear.x)
            for _, m in read_topic(bag, f"{NS}/sim/odom")]
    # ARCOS decelerates at 0.3 m/s^2: from <= 0.5 m/s the base is still within 2 s of the stop command
    assert all(abs(v) < 1e-9 for t, v in odom if t > stopped_at + 2.0)
