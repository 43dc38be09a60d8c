"""MARCO's base heading at the goal (issue 12, point 3), with the composite law: on the kinematic loop of seed 000
with the graph's timing, and once each way round in the pybullet graph.

The camera's goal pose leaves the base's heading free: base yaw traded for pan, with the base shifted
sideways. The image task cannot steer along that family: L J (8x4) has full column rank, so it has no null
space in which a pan-centring task could act, and the base is a unicycle: it cannot move sideways at rest.
Where it ends is set by the path: near the goal the base trails the pan axis like a trailer, so its heading
becomes the direction in which the camera came in. Taking out the camera's sideways offset (vx) faster than
its depth makes the camera come in along its optical axis, and the base then faces the target. Those gains
fade to ones (the plain law) as the image error falls below ``control.axis_gains_fade``: at the goal they
would only amplify image noise along base yaw against pan, which the image hardly sees.

That law trades base yaw against pan, so the two must turn in step. The loop here has the simulator's base,
whose wheels reach a commanded speed within ARCOS's accelerations, a head that follows at once, and the
driver's reports of both at 20 Hz: the law must ramp its command within the base's accelerations from where
the robot is now (the marco_kinematics node does, with ``joint_mapping.limit_change`` from
``marco_kinematics.current_rates``), or the head outruns the base and the target leaves the image.
"""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from marco_helpers import NS, marco_graph, run_summary, wait_sim_time
from test_marco_kinematics import CAMERA, CONFIG_DIR, DT, KIN, PARAMS, S_STAR, TARGET, Z_STAR
from vs_control.features import FeaturePoint2D
from vs_control.joint_mapping import followed, limit_change
from vs_control.interaction import points_in_view, project_points
from vs_control.marco_kinematics import current_rates, faded_axis_gains
from vs_control.servo_task import ServoTask
from vs_runtime.rosargs import load_params_file
from vs_sim.pioneer import PioneerSimParams

# the composite law's own parameters in config/marco.yaml: the gains and the error below which they fade
LAW = yaml.safe_load((CONFIG_DIR / "marco.yaml").read_text())["/**/marco_kinematics"]["ros__parameters"]
AXIS_GAINS, FADE = LAW["control.axis_gains"], LAW["control.axis_gains_fade"]
PLAIN = [1.0] * 6
# (x, y, theta, pan, tilt) turned both ways: the base off to one side and heading away from the target
STARTS = {"left, turned left": (-0.5, 0.3, 0.6, -0.5, 0.0), "right, turned right": (-0.5, -0.3, -0.6, 0.5, 0.0),
          "left, turned right": (-0.4, 0.2, -0.3, 0.3, 0.05), "behind": (-0.5, 0.03, 0.0, 0.0, 0.0),
          "right, turned left": (-0.3, -0.05, 0.17, -0.21, 0.09)}


PLANT = PioneerSimParams()
PLANT_ACCEL = np.array([PLANT.linear_accel, PLANT.angular_accel])
PHYSICS_STEP = load_params_file(CONFIG_DIR / "marco_sim.yaml", "/marco/sim").get("time_step", 0.01)
STEPS_PER_FRAME = int(round(DT / PHYSICS_STEP))
DRIVER_PERIOD = 0.05  # s: pioneer_driver reports odom and joint_states at its publish_rate, 20 Hz


class TargetLost(AssertionError):
    pass


def composite_loop(q0, axis_gains, fade=FADE, seconds=25.0, ramp=True, noise=0.0, seed=0, trace=None):
    """The marco_kinematics node's law on the simulator's robot, with the graph's timing (physics steps of
    10 ms, a frame every 60 ms, the driver's reports of the rates every 50 ms): (time within 1 px of the goal
    for good, final q, final largest error, largest error over the last 3 s).

    ``ramp``: the command changes within the base's accelerations from the rates now, as the node's does.
    ``noise``: px (standard deviation) on each coordinate of each measured centre. ``trace``: a list to which
    each frame's (time, largest error, q) is appended.
    """
    rng = np.random.default_rng(seed)
    task = ServoTask(FeaturePoint2D(S_STAR, Z_STAR, CAMERA), PARAMS["control.gain"], PARAMS["control.interaction"])
    q, within, errors = np.array(q0, float), None, []
    wheels, command = np.zeros(2), np.zeros(4)  # the base's (v, w) and the last command
    report, report_time, command_time = np.zeros(4), 0.0, 0.0  # the driver's last report of (v, w, pan, tilt) rates
    frames = int(round(seconds / DT))
    for step in range(frames * STEPS_PER_FRAME):
        t = step * PHYSICS_STEP
        if t >= report_time + DRIVER_PERIOD - 1e-9 or step == 0:
            report, report_time = np.array([*wheels, *command[2:]]), t
        if step % STEPS_PER_FRAME == 0:
            T = KIN.camera_pose(*q)
            if not points_in_view(T, TARGET, CAMERA).all():
                raise TargetLost(f"target lost at {t:.2f} s")
            s = project_points(T, TARGET, CAMERA)[0] + rng.normal(0.0, noise, (4, 2))
            task.set_current(FeaturePoint2D(s, None, CAMERA))
            error = np.abs(task.error()).max()
            errors.append((t, error))
            if trace is not None:
                trace.append((t, error, q.copy()))
            within = (within if within is not None else t) if error < 1.0 else None
            gains = faded_axis_gains(axis_gains, task.error(), fade)
            q_dot = task.joint_velocity(KIN.jacobian(q[3], q[4]), KIN.params.velocity_limits, axis_gains=gains).q_dot
            if ramp:  # the first frame starts from rest, as the node's does
                now = current_rates(report, t - report_time, t - report_time, command, t - command_time, KIN.params)
                q_dot = limit_change(q_dot, now, KIN.params.acceleration_limits, DT if step else 0.0)[0]
            command, command_time = q_dot, t
        wheels += np.clip(command[:2] - wheels, -PLANT_ACCEL * PHYSICS_STEP, PLANT_ACCEL * PHYSICS_STEP)
        q += PHYSICS_STEP * np.array([wheels[0] * np.cos(q[2]), wheels[0] * np.sin(q[2]), wheels[1], *command[2:]])
    late = max(e for t, e in errors if t > seconds - 3.0)
    return within, q, error, late


def heading_off_target_deg(q) -> float:
    """Angle between the base's heading and the bearing from the base to the target's centre."""
    centre = TARGET.mean(axis=0)
    bearing = np.arctan2(centre[1] - q[1], centre[0] - q[0])
    return float(np.degrees(abs(np.angle(np.exp(1j * (q[2] - bearing))))))


@pytest.mark.parametrize("start", STARTS)
def test_the_base_ends_facing_the_target_and_the_image_converges_as_fast(start):
    plain_time, plain_q, _, _ = composite_loop(STARTS[start], PLAIN)
    time, q, error, _ = composite_loop(STARTS[start], AXIS_GAINS)
    assert error < 0.01 and time is not None
    assert heading_off_target_deg(q) < 6.0, f"base {heading_off_target_deg(q):.1f} deg off the target"
    assert time <= plain_time + 0.5, f"within 1 px after {time:.2f} s, {plain_time:.2f} s with the plain law"
    assert np.allclose(KIN.camera_pose(*q), KIN.camera_pose(0, 0, 0, 0, 0), atol=2e-3), "the camera is at its goal"


@pytest.mark.parametrize("start", ["left, turned right", "behind"])
def test_without_the_ramp_the_head_outruns_the_base_and_the_target_is_lost(start):
    """Must not converge: what the graph did with these gains before the node ramped its commands."""
    with pytest.raises(TargetLost):
        composite_loop(STARTS[start], AXIS_GAINS, ramp=False)


def test_the_plain_law_leaves_the_base_turned_away():
    """Must not face the target: what the axis gains fix (issue 12: base and pan opposed by tens of degrees)."""
    for start in ("left, turned left", "right, turned right"):
        _, q, error, _ = composite_loop(STARTS[start], PLAIN)
        assert error < 0.05 and heading_off_target_deg(q) > 25.0
        assert np.sign(q[2]) == -np.sign(q[3]), "base and pan opposed"


def test_from_random_starts_the_base_ends_facing_the_target():
    """Eight seeded starts, 0.3-0.6 m behind the goal, up to 0.3 m aside, turned up to 34 deg with the head
    turned most of the way back: 0.3-4.5 deg off the target (the plain law 5.3-26.6 deg), 1 px reached up to
    0.4 s later, mostly sooner (README, MARCO)."""
    rng = np.random.default_rng(3)
    for _ in range(8):
        x, y, theta = rng.uniform(-0.6, -0.3), rng.uniform(-0.3, 0.3), rng.uniform(-0.6, 0.6)
        start = (x, y, theta, -0.8 * theta, 0.0)
        plain_time, _, _, _ = composite_loop(start, PLAIN)
        time, q, error, _ = composite_loop(start, AXIS_GAINS)
        assert error < 0.01 and heading_off_target_deg(q) < 5.0, f"from {np.round(start, 2)}: " \
            f"{heading_off_target_deg(q):.1f} deg off the target, error {error:.3f} px"
        assert time <= plain_time + 0.5, \
            f"from {np.round(start, 2)}: 1 px after {time:.2f} s, plain law {plain_time:.2f} s"


@pytest.mark.parametrize("start", ["left, turned right", "behind"])
def test_gains_that_never_fade_keep_a_limit_cycle_on_image_noise(start):
    """0.05 px of noise per centre (the graph's detector: 0.1-0.3 px from the true projection, much of it a
    bias): the constant gains answer it along base yaw against pan with a cycle of pixels, the faded ones
    stay within the plain law's tenths of a pixel."""
    _, _, _, constant = composite_loop(STARTS[start], AXIS_GAINS, fade=0.0, seconds=20.0, noise=0.05, seed=1)
    _, q, _, faded = composite_loop(STARTS[start], AXIS_GAINS, seconds=20.0, noise=0.05, seed=1)
    _, _, _, plain = composite_loop(STARTS[start], PLAIN, seconds=20.0, noise=0.05, seed=1)
    assert constant > 2.0, f"constant gains: {constant:.2f} px over the last 3 s"
    assert faded < max(2 * plain, 0.5), f"faded gains: {faded:.2f} px over the last 3 s, plain law {plain:.2f} px"
    assert heading_off_target_deg(q) < 6.0


def test_faded_gains_fall_linearly_to_the_plain_law():
    gains = np.array([6.0, 1, 1, 1, 2, 1])
    assert np.allclose(faded_axis_gains(gains, [70.0, -3.0], 60.0), gains)  # at or beyond the fade: all of them
    assert np.allclose(faded_axis_gains(gains, [-30.0, 3.0], 60.0), [3.5, 1, 1, 1, 1.5, 1])
    assert np.allclose(faded_axis_gains(gains, [0.0, 0.0], 60.0), 1.0)
    assert np.allclose(faded_axis_gains(gains, [0.0], 0.0), gains)  # fade 0: they never fade
    for bad in (-1.0, np.nan, np.inf):
        with pytest.raises(ValueError):
            faded_axis_gains(gains, [1.0], bad)
    with pytest.raises(ValueError):
        faded_axis_gains(gains, [np.nan], 60.0)


def test_the_rates_now_follow_the_command_since_the_report():
    accel = KIN.params.acceleration_limits
    reported, command = np.array([0.1, 0.2, 0.3, 0.0]), np.array([0.4, -0.5, 0.6, 0.1])
    # reported 40 ms ago, commanded 20 ms ago: the base has ramped 20 ms toward the command, the head reached it
    now = current_rates(reported, 0.04, 0.04, command, 0.02, KIN.params)
    assert np.allclose(now, [0.1 + accel[0] * 0.02, 0.2 - accel[1] * 0.02, 0.6, 0.1])
    # reported after the command: the base has ramped since the report, the head is as reported (held, here)
    now = current_rates(reported, 0.01, 0.01, command, 0.06, KIN.params)
    assert np.allclose(now, [0.1 + accel[0] * 0.01, 0.2 - accel[1] * 0.01, 0.3, 0.0])
    # a base that has had the time reaches the command and no more
    assert np.allclose(current_rates(reported, 1.0, 1.0, command, 1.0, KIN.params)[:2], command[:2])
    assert np.allclose(followed(reported, command, accel, 0.0), reported)
    with pytest.raises(ValueError):
        current_rates(reported, np.nan, 0.0, command, 0.0, KIN.params)


# the graph, one start each way round: behind, aside, and turned away with the head turned back
SWING_PX = 60.0  # px past the start's sideways error that the graph test allows
GRAPH_STARTS = {"left, turned right": {"x": -0.4, "y": 0.2, "theta": -0.3, "pan": 0.3, "tilt": 0.05},
                "right, turned left": {"x": -0.4, "y": -0.2, "theta": 0.3, "pan": -0.3, "tilt": 0.05}}


@pytest.mark.graph
@pytest.mark.parametrize("start", GRAPH_STARTS)
def test_in_the_graph_the_image_converges_without_swinging_and_the_base_faces_the_target(tmp_path, monkeypatch, start):
    """config/marco.yaml's law in the pybullet graph. The plain law ends 19-20 deg off the target from these
    starts. Ramped from the driver's reports as if they were current (they are 0-50 ms old), the gains swung
    the image 150-176 px sideways; never faded, they kept a cycle of pixels at the goal
    (bench/bench_marco_redundancy.py --graph compares the laws)."""
    from vs_tools.bag_analysis import load_servo_log, read_topic

    from vs_runtime.interfaces import TwistStamped

    with marco_graph(tmp_path, monkeypatch, duration=240.0, **GRAPH_STARTS[start]) as (launcher, node, bag):
        # the law's 16 s are counted from its first move: how long the graph takes to come up (camera_info
        # discovered, the driver's e-stop wait) is not the law's, and under load it took 0.4-2.8 s
        moves: list[float] = []
        node.create_subscription(TwistStamped, f"{NS}/sim/cmd_vel", lambda msg: moves.append(
            msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9) if msg.twist.angular.z != 0.0 else None, 10)
        wait_sim_time(node, 8.0, timeout=120, until=lambda: bool(moves))
        assert moves, "the law did not move the robot in 8 s of simulated time; " + launcher.log_text[-3000:]
        wait_sim_time(node, min(moves) + 16.0, timeout=220)
        t_stop = node.sim_time
        launcher.request_stop()
    log = load_servo_log(bag, NS)
    assert len(log.t) > 100 and len(log.lost_t) == 0, launcher.log_text[-3000:]
    sideways = (log.features[:, :, 0] - log.desired[:, 0]).mean(axis=1)
    # a swing: the image's sideways error grows beyond where it started (6-40 px in eight runs from these
    # starts; ramped from the reports as if current: 83-105 px past a start of 71 px)
    swing = np.abs(sideways).max() - abs(sideways[0])
    assert swing < SWING_PX, f"swung {swing:.0f} px past the start's {abs(sideways[0]):.0f} px; " + run_summary(
        log, launcher.log_text)
    final = np.abs(log.error[(log.t > t_stop - 3.0) & (log.t <= t_stop)])
    assert final.max() < 1.0, f"{final.max():.2f} px over the last 3 s; " + run_summary(log, launcher.log_text)
    odom = read_topic(bag, f"{NS}/sim/odom")[-1][1]
    o = odom.pose.pose
    q = (o.position.x, o.position.y, 2 * np.arctan2(o.orientation.z, o.orientation.w))
    # 1.2-5.2 deg in eight runs (the runs differ: the driver's reports come when they come); the plain law
    # 18.9-19.3 deg
    assert heading_off_target_deg(q) < 8.0, f"base {heading_off_target_deg(q):.1f} deg off the target"
