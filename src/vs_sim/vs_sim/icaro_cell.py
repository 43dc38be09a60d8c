"""The I.Ca.Ro. cell of the simulator (seed 002): the platform under carriage forces and brakes, the target
on the table and the eye-in-hand camera, with the truth a test compares against. No middleware here.

Every physics step the forces come from one of two hosts (``torque_loop.host``): ``sim``, the
vs_control.icaro_torque_loop.TorqueLoop run right here on the step's joint state (the plant's own
process, as gz_ros2_control runs its controllers); or ``driver``, the last sim/joint_effort and
sim/brakes that icaro_driver sent. The cell counts the distinct force commands it applied, the
torque-loop rate that bench/bench_icaro_torque_loop.py compares between the two.

The gripper (sim/gripper) picks the part when it closes with the part's top centre within
``gripper.reach`` of its grasp point (``gripper.grasp_point_e`` on the platform); otherwise it closes on
nothing. Opening lets the part go (vs_sim.icaro_scene.CylinderTarget: set down on the table or falling).
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from vs_control.icaro_torque_loop import TorqueCommand, TorqueLoop
from vs_sim.icaro_loop import IcaroScenario
from vs_sim.icaro_scene import R_WORLD_E, CylinderTarget, EyeInHandCamera, IcaroBody
from vs_sim.nxc100_scene import rendering_camera
from vs_sim.world import SimWorld

HOSTS = ("sim", "driver")


class IcaroCell:
    """The platform, its camera and the target in ``world``, O_q at ``base_position`` (world, m)."""

    def __init__(self, world: SimWorld, scenario: IcaroScenario, base_position: ArrayLike,
                 loop: TorqueLoop | None) -> None:
        self.world, self.scenario, self.loop = world, scenario, loop
        self.base_position = np.asarray(base_position, float)
        self.body = IcaroBody(world, scenario.robot, self.base_position, scenario.q0)
        p = scenario.params
        self.target = CylinderTarget(world, self.base_position + scenario.target_points @ R_WORLD_E.T,
                                     float(p["target.circle_diameter"]), mass=float(p["target.mass"]))
        self.grasp_point_e = np.asarray(p["gripper.grasp_point_e"], float)
        self.reach = float(p["gripper.reach"])
        if self.grasp_point_e.shape != (3,) or not np.all(np.isfinite(self.grasp_point_e)) or not self.reach > 0:
            raise ValueError(f"gripper.grasp_point_e needs 3 finite values and gripper.reach > 0, got "
                             f"{self.grasp_point_e.tolist()} and {self.reach}")
        self.gripper_closed = False
        self.eye = EyeInHandCamera(scenario.camera, scenario.R_e_c_true, scenario.camera_position_e)
        self.render_camera = rendering_camera(scenario.camera, world.renderer)
        self.body.brake(True)  # braked until a controller drives it
        self.effort = np.zeros(3)  # driver host: the last sim/joint_effort, applied every step
        self.last = TorqueCommand(np.zeros(3), True, "no command yet")
        self.commands = 0  # distinct force commands applied (one per step with the loop here)
        self._fresh = False

    def command(self, effort: ArrayLike | None = None, brakes: bool | None = None) -> None:
        """Driver host: forces (N, carriage order) and the brakes, kept until the next ones."""
        if effort is not None:
            effort = np.asarray(effort, float)
            if effort.shape != (3,) or not np.all(np.isfinite(effort)):
                raise ValueError(f"sim/joint_effort needs 3 finite efforts, got {effort.tolist()}")
            self.effort, self._fresh = effort, True
        if brakes is not None:
            self.body.brake(brakes)

    def set_gripper(self, closed: bool) -> bool:
        """Close (pick the part if it is within reach) or open (let it go); returns whether a part is held."""
        closed = bool(closed)
        if closed and not self.gripper_closed:
            gap = np.linalg.norm(self.part_position() - self.grasp_point())
            if gap <= self.reach:
                self.target.grasp(self.body.body, IcaroBody.PLATFORM_LINK)
        elif not closed and self.gripper_closed:
            self.target.release()
        self.gripper_closed = closed
        return self.target.held_by is not None

    def grasp_point(self) -> np.ndarray:
        """Where the fingers close, in the fixed frame (F_e axes, m)."""
        q, _ = self.body.joint_state()
        return self.scenario.robot.position(q) + self.grasp_point_e

    def part_position(self) -> np.ndarray:
        """The part's top centre in the fixed frame (F_e axes, m): the simulator's truth of where it is."""
        return R_WORLD_E.T @ (self.target.top_world - self.base_position)

    def step(self, t: float) -> None:
        """Forces for the physics step from simulated time ``t`` (s), from the loop here or the driver's
        last command."""
        q, q_dot = self.body.joint_state()
        if self.loop is not None:
            self.last = self.loop.step(t, q, q_dot)
            self.body.brake(self.last.brakes)
            self.commands += 1
            effort = self.last.torque
        else:
            effort = np.zeros(3) if self.body.braked else self.effort
            self.commands += self._fresh
            self._fresh = False
        self.body.apply(effort)

    def render(self) -> np.ndarray:
        return self.world.render(self.render_camera, self.camera_pose_world())

    def camera_pose_world(self) -> np.ndarray:
        return self.eye.pose_world(self.body.platform_pose_world())

    def true_pixels(self) -> np.ndarray:
        """The four circle centres' projections (p4p_pose's order), or none when one is behind the camera."""
        q, _ = self.body.joint_state()
        points = self.scenario.points_in_camera(q)
        return self.scenario.camera.project(points) if np.all(points[:, 2] > 0) else np.zeros((0, 2))

    def grasp_error(self) -> np.ndarray:
        """Platform position minus the grasp's (F_e axes, m): where the true camera sees t_d."""
        q, _ = self.body.joint_state()
        robot = self.scenario.robot
        return robot.position(q) - robot.position(self.scenario.goal_q())
