"""pybullet stand-in for the hardware: renders the camera, moves the robot, publishes /clock, /tf, ground truth.

The node holds what every scene has (vs_sim.node_scenes.base): the world and its physics step, simulated
time and /clock, the camera frames' schedule, lockstep, a camera blackout on demand and sensor noise, and
/diagnostics. ``scene`` chooses what stands in the world, each in a module of vs_sim.node_scenes that says
what it publishes and takes: ``blobs`` (a camera before the 4-blob target), ``marco`` (the Pioneer 2 with
its pan/tilt camera, seed 004), ``nxc100`` (the HP3JC arm before two webcams, seed 001), ``stereo_ibvs``
(an arm with a stereo rig on its flange, seed 003) and ``icaro`` (the I.Ca.Ro. platform under carriage
forces, seed 002).

Every camera frame (a stereo pair: once) is announced on ``sim/frame_time``, a TimeReference stamped
with the frame's simulated time whose ``time_ref`` is the system clock's time as the image goes out:
a command stamped with that frame can then be timed from the camera, the image transport included.

TF (REP 105): the true poses of what moves go on /tf every frame under names of their own,
``ground_truth/<frame>`` (vs_common.tf.GROUND_TRUTH_PREFIX): the robot's own frames come from its
driver's odometry and vs_drivers.robot_state, and a second parent would break their tree. What is fixed
goes on /tf_static: an arm's ``world`` -> ``base_link``, the NXC-100's cameras, and in the MARCO scene
``world`` -> ``odom`` as the identity, because the simulated odometry (``sim/odom``) is the true pose in
world coordinates. So one tree, rooted at ``world``, holds the robot as its driver sees it
(world -> odom -> base_link -> ... -> camera_optical_frame) and the truth beside it
(world -> ground_truth/base_link, world -> ground_truth/camera_optical_frame).

Runs reproducibly: a seed for the image noise, a fixed physics step, and a lockstep mode in which
simulated time stops after each camera frame until the graph has answered it: a message stamped
with that frame's time on every topic of ``lockstep.topics`` ("topic:pkg/msg/Type" entries), so a
result does not depend on how fast the machine is. A frame unanswered for ``lockstep.timeout`` wall
seconds ends lockstep: time then runs free at ``real_time_factor`` (1 if that is 0, "as fast as the
graph answers"), as a real robot's would, so that a driver's watchdog on simulated time stops the
robot as soon as it would on hardware, until every lockstep topic answers one frame again
(:class:`vs_sim.lockstep.LockstepGate`; the state is on /diagnostics). Until the graph has answered a
frame, for up to ``lockstep.startup_timeout``, an unanswered frame lets the next one go in lockstep
instead: the graph is still coming up. While it waits, it publishes
/clock again, unchanged, every ``HEARTBEAT_S`` of wall time: a simulator that waits is alive, and
the drivers hold a robot whose simulator falls silent (vs_drivers.guarded_driver).
"""
from __future__ import annotations

import math
import time

import numpy as np

from vs_common.diagnostics import DIAGNOSTICS_TOPIC, OK, WARN, diagnostic_array
from vs_common.params_util import declare_params
from vs_common.stamps import stamp_ns as stamp_to_ns
from vs_common.tf import StaticTransformBroadcaster, TransformBroadcaster
from vs_runtime.interfaces import Bool, Clock, DiagnosticArray, TimeReference, get_message
from vs_runtime.ros import Node, Time, run_node
from vs_sim.camera_noise import SensorNoise
from vs_sim.lockstep import FREE_RUNNING, LockstepGate
from vs_sim.node_scenes import SCENES
from vs_sim.world import SimWorld

HEARTBEAT_S = 0.1  # wall s between two /clock messages while time stands still in lockstep

COMMON = {
    "scene": "blobs", "time_step": 0.01, "real_time_factor": 1.0, "renderer": "auto", "seed": 0,
    "world_frame": "world",
    "camera.width": 640, "camera.height": 480, "camera.fx": 579.41, "camera.fy": 579.41,
    "camera.cx": 319.5, "camera.cy": 239.5,
    "camera.frame_id": "camera_optical_frame", "camera.noise_std": 0.0,
    "lockstep.topics": [""], "lockstep.timeout": 2.0, "lockstep.startup_timeout": 30.0,
}
# every parameter the node may declare, whatever the scene (tests/test_param_files.py)
PARAMETERS = {**COMMON, **{k: v for kind in SCENES.values() for k, v in kind.PARAMETERS.items()}}


class SimNode(Node):
    def __init__(self) -> None:
        super().__init__("sim")
        if self.get_parameter("use_sim_time").value:
            raise ValueError("the simulator is the clock (/clock): it cannot run on simulated time; "
                             "give it use_sim_time:=false (a /** parameter file section set it true)")
        name = self.declare_parameter("scene", COMMON["scene"]).value
        if name not in SCENES:
            raise ValueError(f"unknown scene {name!r}: expected one of {sorted(SCENES)}")
        kind = SCENES[name]
        # a scene's defaults replace the common ones (the I.Ca.Ro. camera, its step)
        p = {"scene": name, **declare_params(self, {k: v for k, v in {**COMMON, **kind.PARAMETERS}.items()
                                                     if k != "scene"})}
        self.p = p
        self.world = SimWorld(p["time_step"], p["renderer"], ground=kind.lays_ground)
        self.noise = SensorNoise(p["camera.noise_std"], p["seed"])
        self.step_count = 0
        self.frame_time_pub = self.create_publisher(TimeReference, "sim/frame_time", 10)
        self.tf = TransformBroadcaster(self)
        self.scene = kind(self, p)
        self.frame_period = p["camera.period"] if "camera.period" in p else 1.0 / p["camera.rate"]
        self.frame_steps = self.frame_period / p["time_step"]  # each frame on the step nearest its time
        if not self.frame_steps >= 1 - 1e-9:
            raise ValueError(f"the camera period {self.frame_period} s is shorter than time_step {p['time_step']}")
        self.steps_per_frame = math.ceil(self.frame_steps - 1e-9)
        self.frame_slots = 1  # frames scheduled so far
        self.next_frame_step = round(self.frame_steps)
        # steps a frame's answer may take before the scene needs it (its vision delay): the physics runs
        # on meanwhile, beside the graph's work on the frame
        self.answer_deadline = 0
        self.frames = 0
        self.graph_present = False  # lockstep: set once every camera topic has a reader

        # a failing camera, on demand: while true, frames are a uniform grey (tests of a lost pattern)
        self.blackout = False
        self.create_subscription(Bool, "sim/camera_blackout", lambda m: setattr(self, "blackout", bool(m.data)), 10)
        self.clock_pub = self.create_publisher(Clock, "/clock", 10)
        self.tf_static = StaticTransformBroadcaster(self)  # kept: its latched sample lives with its writer
        self.tf_static.send(self.scene.fixed_transforms(self._sim_time().to_msg()))
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.lockstep = [entry for entry in p["lockstep.topics"] if entry]
        if self.lockstep:  # a frame is answered once the scene's own controller has its inputs
            self.lockstep = list(dict.fromkeys(self.lockstep + self.scene.answers_added))
        self.gate = LockstepGate(self.lockstep, p["lockstep.timeout"],
                                 startup_timeout=p["lockstep.startup_timeout"]) if self.lockstep else None
        self.answer_subs: list = []
        for entry in self.lockstep:
            if entry in self.scene.answer_subscriptions:
                self.answer_subs.append(self.scene.answer_subscriptions[entry])
                continue
            topic, _, type_name = entry.partition(":")
            if not type_name:
                raise ValueError(f"lockstep.topics entry {entry!r}: expected 'topic:pkg/msg/Type'")
            msg_type = get_message(type_name)
            if not hasattr(msg_type(), "header"):
                raise ValueError(f"lockstep.topics entry {entry!r}: {type_name} has no header, so no stamp "
                                 "to say which frame it answers")
            self.answer_subs.append(self.create_subscription(
                msg_type, topic, lambda msg, t=entry: self.answered(t, msg.header.stamp), 10))
        rtf = p["real_time_factor"]
        self.budget = 0.0
        self.last_wall = self.last_clock_wall = time.monotonic()
        self.create_timer(p["time_step"] / rtf if rtf > 0 else 1e-3, self._tick)
        self.create_timer(1.0, self._report)
        # the achieved real-time factor: since simulated time first ran, and over the last report period,
        # with the wall time spent making frames (render and publish), to show where the time goes
        self.run_start_wall: float | None = None
        self.window = (time.monotonic(), 0.0, 0.0, 0)  # wall, sim time, frame work (s), frames at its start
        self.frame_work = 0.0
        camera = self.scene.camera
        self.get_logger().info(
            f"scene {name}, renderer {self.world.renderer}, camera {camera.width}x{camera.height} "
            f"every {self.frame_period:.4g} s, lockstep on {self.lockstep or 'nothing'}")

    def camera_image(self, rgb: np.ndarray) -> np.ndarray:
        """A rendered frame as the camera delivers it: grey in a blackout, with sensor noise if asked for."""
        if self.blackout:
            rgb = np.full_like(rgb, 128)
        return self.noise.apply(rgb)

    def answered(self, entry: str, stamp) -> None:
        """A message on lockstep entry ``entry`` stamped ``stamp`` (builtin_interfaces/Time): nothing unless
        the entry is one."""
        gate = self.gate
        if gate is None or entry not in self.lockstep:
            return
        try:
            stamp_ns = stamp_to_ns(stamp)
        except ValueError:
            return  # a malformed stamp names no frame
        waiting = bool(gate.awaiting)
        if gate.answer(entry, stamp_ns):
            # the simulated time of the switch: the frames after it are the ones waited for
            self.get_logger().info(
                f"lockstep: every lockstep topic answered the frame at {stamp_ns / 1e9:.3f} s: back in lockstep "
                f"at {self._sim_time().nanoseconds / 1e9:.3f} s, after "
                f"{time.monotonic() - gate.free_since:.1f} s of free running")
        elif waiting and not gate.awaiting:
            # the frame is answered in full: time goes on now, not up to a timer period later (10 ms of
            # each frame at real-time factor 1)
            self._tick()

    def _sim_time(self) -> Time:
        return Time(nanoseconds=int(round(self.step_count * self.p["time_step"] * 1e9)))

    def _graph_present(self) -> bool:
        """In lockstep, time starts once every camera topic has a reader and every lockstep topic a
        writer: a frame published before the graph's discovery matched (seconds, with Fast DDS on a
        loaded machine) would reach nobody, or its answer would, and the wait for it would end only at
        the lockstep time-out, in free running."""
        if not self.graph_present:
            self.graph_present = (all(pub.get_subscription_count() > 0 for pub in self.scene.camera_publishers())
                                  and all(sub.get_publisher_count() > 0 for sub in self.answer_subs))
            if self.graph_present:
                self.get_logger().info("lockstep: every camera topic has a reader and every lockstep topic a "
                                       "writer: simulated time runs")
        return self.graph_present

    def _tick(self) -> None:
        now = time.monotonic()
        elapsed, self.last_wall = now - self.last_wall, now
        gate = self.gate
        if gate is not None and not self._graph_present():
            return
        dt = self.p["time_step"]
        rate = self._rate()
        # real-time pacing by a budget of simulated time, so slow frames are caught up, not lost. The wall
        # time a frame waits for its answer counts: a graph that answers within the frame period then
        # costs no simulated time (left out, each frame took its period plus the wait: 0.74x real time)
        self.budget = self.budget + elapsed * rate if rate > 0 else dt * self.steps_per_frame
        self.budget = min(self.budget, dt * self.steps_per_frame)
        if gate is not None:
            was, skips = gate.state, gate.startup_skips
            if self.step_count >= self.answer_deadline and gate.blocked(now):
                # simulated time stands still while the graph works on the last frame; the clock says so
                if now - self.last_clock_wall >= HEARTBEAT_S:
                    self.clock_pub.publish(Clock(clock=self._sim_time().to_msg()))
                    self.last_clock_wall = now
                return
            if gate.startup_skips != skips:
                self.get_logger().info(
                    f"lockstep: no answer on every lockstep topic for {gate.timeout} s while the graph comes up: "
                    f"the next frame goes, still in lockstep", throttle_duration_sec=5.0)
            if gate.state != was:
                self.get_logger().warning(
                    f"lockstep: no answer on {gate.silent} for {gate.timeout} s: going on, free running at "
                    f"real-time factor {self._rate():g} until every lockstep topic answers a frame")
        if self.run_start_wall is None and self.budget >= dt * (1 - 1e-9):
            self.run_start_wall = now
        scene = self.scene
        while self.budget >= dt * (1 - 1e-9):
            if gate is not None and self.step_count >= self.answer_deadline and gate.blocked(time.monotonic()):
                break
            self.budget -= dt
            scene.before_physics(dt)
            self.world.step()
            self.step_count += 1
            scene.after_physics(dt)
            stamp = self._sim_time().to_msg()
            frame_due = self.step_count == self.next_frame_step
            if frame_due or scene.clock_every_step:
                self.clock_pub.publish(Clock(clock=stamp))
                self.last_clock_wall = now
            scene.publish_state(stamp, frame_due)
            if frame_due:
                self.frame_slots += 1
                self.next_frame_step = round(self.frame_slots * self.frame_steps)
                started = time.perf_counter()
                scene.publish_frame(stamp, self._await_answers)
                self.frames += 1
                self.frame_work += time.perf_counter() - started
                # the gate follows one frame: the next goes out only once this one is answered
                self.answer_deadline = min(self.step_count + scene.answer_lead, self.next_frame_step - 1)

    def _rate(self) -> float:
        """Simulated seconds per wall second (0: as fast as lockstep allows), as the gate's state sets it."""
        rtf = self.p["real_time_factor"]
        return rtf if self.gate is None else self.gate.rate(rtf)

    def _await_answers(self, stamp) -> None:
        """Lockstep: simulated time stops until every lockstep topic has answered the frame of ``stamp``
        (free running: the gate watches for the answers). Called before the frame goes out, so that no
        answer can arrive before the gate expects it."""
        if self.gate is not None:
            self.gate.frame(stamp_to_ns(stamp), time.monotonic())

    def _report(self) -> None:
        now = time.monotonic()
        wall0, sim0, work0, frames0 = self.window
        self.window = (now, self.world.time, self.frame_work, self.frames)
        wall, frames = now - wall0, self.frames - frames0
        run = now - self.run_start_wall if self.run_start_wall is not None else 0.0
        gate = self.gate
        values = {"sim_time": f"{self.world.time:.3f}", "frames": self.frames,
                  # simulated s per wall s over the last period, and since simulated time first ran
                  "real_time_factor": f"{(self.world.time - sim0) / wall:.3f}",
                  "real_time_factor_run": f"{self.world.time / run:.3f}" if run > 0 else "0.000",
                  "real_time_factor_asked": f"{self.p['real_time_factor']:g}",
                  # wall ms per camera frame spent rendering and publishing it (the rest: physics, waiting)
                  "frame_ms": f"{1000 * (self.frame_work - work0) / frames:.1f}" if frames else "",
                  "renderer": self.world.renderer,
                  "shadow_pass": ("n/a" if self.world.renderer != "egl" else
                                  "kept: " + self.world.shadow_pass_kept if self.world.shadow_pass_kept else "off"),
                  "lockstep": "off" if gate is None else gate.state,
                  "lockstep_timeouts": 0 if gate is None else gate.timeouts,
                  "lockstep_startup_skips": 0 if gate is None else gate.startup_skips,
                  **self.scene.diagnostics(now)}
        # a time-out leaves a WARN behind: the run no longer is reproducible, even once back in lockstep
        level, message = OK, "running"
        if gate is not None and gate.state == FREE_RUNNING:
            level = WARN
            message = (f"lockstep: free running for {time.monotonic() - gate.free_since:.1f} s, "
                       f"no answer on {gate.silent}")
        elif gate is not None and gate.timeouts:
            level, message = WARN, f"back in lockstep, after {gate.timeouts} lockstep time-out(s)"
        self.diag_pub.publish(diagnostic_array(
            self._sim_time().to_msg(), f"{self.get_name()}: simulator", level, message, values))

    def destroy_node(self) -> None:
        self.scene.close()
        self.world.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(SimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
