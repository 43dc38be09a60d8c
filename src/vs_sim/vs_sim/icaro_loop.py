"""I.Ca.Ro. closed loop without middleware: the lumped dynamics at the dSPACE rate, the eye-in-hand camera
at 30 fps with its latency and centroid noise, P4P, FIR filtering and the two visual PD laws (seed 002).

The plant integrates vs_control.icaro's model (semi-implicit Euler at the control rate); the camera
sees the four circle centres of the target through the *true* camera mounting, while the controller
uses the calibrated R_e^c. When the target is not fully in view the controller holds the platform
(gravity compensation and joint damping only), as a robot that has lost its reference must.

``equilibrium`` is the model's prediction of where a law comes to rest (its static forces against the
gravity load), which bench/bench_icaro_experiments.py sets against these runs and the pybullet plant.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import root
from scipy.spatial.transform import Rotation

from vs_common.camera_model import PinholeCamera
from vs_common.config_files import config_dir
from vs_runtime.rosargs import load_params_file
from vs_control.icaro import IcaroRobot, check_rotation
from vs_control.icaro_torque_loop import FirFilter, camera_from_params, make_law
from vs_perception.pose import circle_points, square_centre, target_pose

CONFIG = config_dir()


def scenario_parameters(config: Path = CONFIG) -> dict:
    """The simulator's flat I.Ca.Ro. parameters as the two files give them."""
    return {**load_params_file(config / "icaro.yaml", "/icaro/sim"),
            **load_params_file(config / "icaro_sim.yaml", "/icaro/sim")}


@dataclass(frozen=True)
class IcaroScenario:
    robot: IcaroRobot
    camera: PinholeCamera
    R_e_c: np.ndarray          # as calibrated (the controller's)
    R_e_c_true: np.ndarray     # as mounted (the camera's)
    camera_position_e: np.ndarray
    target_points: np.ndarray  # (4,3) circle centres, fixed frame, in the target frame's order
    side: float
    q0: np.ndarray
    params: dict

    @classmethod
    def load(cls, config: Path = CONFIG) -> "IcaroScenario":
        return cls.from_params(scenario_parameters(config))

    @classmethod
    def from_params(cls, p: dict) -> "IcaroScenario":
        """From the flat parameters of config/icaro.yaml and config/icaro_sim.yaml (the simulator's)."""
        side = float(p["target.side"])
        yaw = Rotation.from_euler("z", p["target.yaw_deg"], degrees=True).as_matrix()
        # the target frame: origin on one circle, x and y along the square's sides, z_o up (out of the table,
        # i.e. towards the camera, -z_e), so its corners are (0,0), (d,0), (d,d), (0,d)
        corners = np.array([[0.0, 0.0, 0.0], [side, 0.0, 0.0], [side, side, 0.0], [0.0, side, 0.0]])
        R_f_o = yaw @ np.diag([1.0, -1.0, -1.0])
        centre = np.asarray(p["target.center"], float)
        points = (corners - [side / 2, side / 2, 0.0]) @ R_f_o.T + centre
        return cls(IcaroRobot.from_params(p), camera_from_params(p),
                   check_rotation(p["camera.R_e_c"], "camera.R_e_c", 1e-6),
                   check_rotation(p["camera.R_e_c_true"], "camera.R_e_c_true", 1e-6),
                   np.asarray(p["camera.position_e"], float), points, side, np.asarray(p["start.q"], float), p)

    @property
    def object_points(self) -> np.ndarray:
        return circle_points(self.side)

    def points_in_camera(self, q: np.ndarray, R_e_c: np.ndarray | None = None) -> np.ndarray:
        """The circle centres in F_c with the platform at q (through the true mounting unless told)."""
        R = self.R_e_c_true if R_e_c is None else R_e_c
        return (self.target_points - self.robot.position(q) - self.camera_position_e) @ R.T

    def goal_q(self) -> np.ndarray:
        """Carriages where the true camera sees the target centre at control.t_d (the grasp)."""
        t_d = np.asarray(self.params["control.t_d"], float)
        centre = self.target_points.mean(axis=0)
        return self.robot.joints(centre - self.R_e_c_true.T @ t_d - self.camera_position_e)

    def t_d_through(self, R_e_c: np.ndarray) -> np.ndarray:
        """PBVS's t_d when the grasp is given on the platform (where the gripper's fingers hold the target,
        F_e) and turned into F_c through ``R_e_c``: right for the true mounting; through a wrong one PBVS
        servoes to where the true camera sees the target at this t_d, (I - R_true^T R_e_c) ^e t off the
        grasp (section 5). IBVS's s_d, read by the camera at the goal, needs no R_e^c."""
        grasp_e = self.R_e_c_true.T @ np.asarray(self.params["control.t_d"], float)  # target from the camera, F_e
        return np.asarray(R_e_c, float) @ grasp_e

    def desired_features(self) -> tuple[np.ndarray, np.ndarray]:
        """s_d (4,2, normalised) and Z_d, read with the robot at its goal, as the seed teaches them."""
        P = self.points_in_camera(self.goal_q())
        return P[:, :2] / P[:, 2:], P[:, 2]


@dataclass
class IcaroRun:
    t: list[float] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)
    tau: list[np.ndarray] = field(default_factory=list)
    t_B: list[np.ndarray] = field(default_factory=list)        # filtered estimate at each frame (PBVS)
    frames_lost: int = 0


def simulate(scenario: IcaroScenario, law: str | None = None, duration: float = 4.0, seed: int | None = 0,
             **overrides) -> IcaroRun:
    """Run ``law`` (pbvs | ibvs; default control.law) from start.q; ``overrides`` replace flat parameters."""
    p = {**scenario.params, **overrides}
    law = law or p["control.law"]
    robot, cam = scenario.robot, scenario.camera
    rng = np.random.default_rng(seed) if seed is not None else None
    dt, frame_dt = 1.0 / float(p["control.rate"]), 1.0 / float(p["camera.rate"])
    latency = float(p["camera.latency"])
    hold_damping = float(p["control.hold_damping"])
    s_d, z_d = scenario.desired_features() if law == "ibvs" else (None, None)
    ctrl = make_law(p, robot, law, s_d, z_d)
    fir = FirFilter(int(p["control.fir.taps"]), float(p["control.fir.cutoff"]), float(p["camera.rate"]))
    q, q_dot = scenario.q0.astype(float).copy(), np.zeros(3)
    pending: deque[tuple[float, np.ndarray | None]] = deque()  # (time it reaches the controller, measurement)
    measurement, run, next_frame = None, IcaroRun(), 0.0
    for k in range(int(round(duration / dt))):
        t = k * dt
        if t >= next_frame - 1e-12:
            next_frame += frame_dt
            pending.append((t + latency, camera_frame(scenario, q, rng, float(p["camera.noise_px"]))))
        while pending and pending[0][0] <= t + 1e-12:
            pixels = pending.popleft()[1]
            if pixels is None:
                run.frames_lost += 1
                measurement = None
                fir.reset()
            else:
                measurement = fir(_features(law, pixels, cam, scenario))
                if law == "pbvs":
                    run.t_B.append(measurement)
        if measurement is None:
            tau = robot.gravity() - hold_damping * q_dot  # no reference: brake to a stop and stay there
        else:
            tau = ctrl.torque(measurement if law == "pbvs" else measurement.reshape(-1, 2), q_dot)
        q_dot = q_dot + robot.acceleration(q, q_dot, tau) * dt
        q = q + q_dot * dt
        run.t.append(t)
        run.q.append(q.copy())
        run.tau.append(np.clip(tau, -robot.force_max, robot.force_max))
    return run


def camera_frame(scenario: IcaroScenario, q: np.ndarray, rng: np.random.Generator | None,
                 noise_px: float) -> np.ndarray | None:
    """The four centroids (pixels) the vision unit reports, or None when a circle is not in view."""
    cam = scenario.camera
    P = scenario.points_in_camera(q)
    if np.any(P[:, 2] <= 0):
        return None
    uv = cam.project(P)
    if not cam.in_view(uv, margin=scenario.params["target.circle_diameter"] / 2 * cam.fx / P[:, 2].min()).all():
        return None
    return uv + (rng.normal(0.0, noise_px, uv.shape) if rng is not None and noise_px > 0 else 0.0)


def _features(law: str, pixels: np.ndarray, cam: PinholeCamera, scenario: IcaroScenario) -> np.ndarray:
    if law == "pbvs":
        return square_centre(target_pose(pixels, cam, scenario.object_points), scenario.side)
    return cam.normalize(pixels).ravel()


def grasp_errors(scenario: IcaroScenario, run: IcaroRun) -> np.ndarray:
    """(N,3): the platform's position minus the grasp's at each step, F_e axes, m."""
    robot = scenario.robot
    return np.array([robot.position(q) for q in run.q]) - robot.position(scenario.goal_q())


def settling_time(run: IcaroRun, errors: np.ndarray, tol: float = 0.001) -> float | None:
    """The time from which the platform stays within ``tol`` (m) of the grasp, None if it ends outside."""
    outside = np.flatnonzero(np.linalg.norm(errors, axis=1) > tol)
    if outside.size and outside[-1] == len(errors) - 1:
        return None
    return run.t[outside[-1] + 1] if outside.size else 0.0


def equilibrium(scenario: IcaroScenario, law: str, **overrides) -> np.ndarray:
    """Where ``law`` holds the platform at rest, as its offset from the grasp (F_e, m): the position whose
    noise-free vision makes the law's force balance the gravity load (the PD alone, without
    compensation; with compensation and a wrong R_e^c, the goal it servoes to). Solved on the law
    itself, so IBVS's image-plane stiffness, which changes with depth, is in it."""
    p = {**scenario.params, **overrides}
    robot = scenario.robot
    s_d, z_d = scenario.desired_features() if law == "ibvs" else (None, None)
    ctrl = make_law(p, robot, law, s_d, z_d)
    goal = robot.position(scenario.goal_q())

    def residual(offset: np.ndarray) -> np.ndarray:
        q = robot.J @ (goal + offset)  # no stroke check: the solver may look outside the strokes on its way
        P = scenario.points_in_camera(q)
        vision = P.mean(axis=0) if law == "pbvs" else P[:, :2] / P[:, 2:]
        return ctrl.torque(vision, np.zeros(3)) - robot.gravity(q)

    solution = root(residual, np.zeros(3))
    if np.abs(residual(solution.x)).max() > 1e-6:  # N: a fraction of a micrometre at these stiffnesses
        raise RuntimeError(f"{law}: no static equilibrium found ({solution.message})")
    return solution.x
