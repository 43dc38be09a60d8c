"""I.Ca.Ro. in pybullet (seed 002): the 3-CPU translating platform under torque control, its eye-in-hand
camera, and the cylinder target with four white circles on its top.

The platform only translates, with q_dot = J v_e and a diagonal mass matrix (vs_control.icaro), so
a serial chain of three prismatic joints along the slideways has the same kinematics and, with
link masses chosen as below, the same dynamics and gravity load: link k moves with the sum of the
slideway motions up to k, the axes are orthogonal, so M_jj = (mass of links j..3) and the load on
joint j is that mass's weight along slideway j. Links 1 and 2 carry the carriage-mass differences,
link 3 (the platform) m_p + m_3; equal carriages leave links 1 and 2 nearly massless.

World frame: z up, the slideways' meeting point O_q at ``base_position``; the robot's fixed frame
with F_e's axes (x_e = x, y_e = -y, z_e down) is ``R_WORLD_E``.
"""
from __future__ import annotations

import numpy as np
import pybullet as pb
from numpy.typing import ArrayLike

from vs_common.camera_model import PinholeCamera
from vs_common.transforms import make_transform
from vs_control.icaro import IcaroRobot
from vs_sim.world import SimWorld

R_WORLD_E = np.diag([1.0, -1.0, -1.0])
_NEARLY_MASSLESS = 1e-3  # kg: pybullet treats mass 0 as fixed


class IcaroBody:
    """The platform in a :class:`SimWorld`, driven by carriage forces (N), joint positions in m."""

    PLATFORM_LINK = 2  # the chain's last link: the platform, which carries the camera and the gripper

    def __init__(self, world: SimWorld, robot: IcaroRobot, base_position: ArrayLike, q0: ArrayLike) -> None:
        self.world, self.robot = world, robot
        self.base_position = np.asarray(base_position, float)
        c = world.client
        m = robot.carriage_masses
        masses = [max(m[0] - m[1], _NEARLY_MASSLESS), max(m[1] - m[2], _NEARLY_MASSLESS),
                  robot.platform_mass + m[2]]
        axes = [R_WORLD_E @ robot.J[i] for i in range(3)]  # slideway i in the world: row i of J, in F_e axes
        plate = pb.createVisualShape(pb.GEOM_CYLINDER, radius=0.09, length=0.02, rgbaColor=[0.55, 0.57, 0.6, 1],
                                     specularColor=[0, 0, 0], physicsClientId=c)
        self.body = pb.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=-1,
            basePosition=self.base_position.tolist(),
            linkMasses=masses, linkCollisionShapeIndices=[-1] * 3, linkVisualShapeIndices=[-1, -1, plate],
            linkPositions=[[0, 0, 0]] * 3, linkOrientations=[[0, 0, 0, 1]] * 3,
            linkInertialFramePositions=[[0, 0, 0]] * 3, linkInertialFrameOrientations=[[0, 0, 0, 1]] * 3,
            linkParentIndices=[0, 1, 2], linkJointTypes=[pb.JOINT_PRISMATIC] * 3,
            linkJointAxis=[a.tolist() for a in axes], physicsClientId=c)
        for j in range(3):
            pb.changeDynamics(self.body, j, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                              physicsClientId=c)
            # torque control: the default velocity motors must let go
            pb.setJointMotorControl2(self.body, j, pb.VELOCITY_CONTROL, force=0.0, physicsClientId=c)
        self.reset(q0)
        self.applied = np.zeros(3)
        self.braked = False

    def reset(self, q: ArrayLike, q_dot: ArrayLike | None = None) -> None:
        q = np.asarray(q, float)
        q_dot = np.zeros(3) if q_dot is None else np.asarray(q_dot, float)
        for j in range(3):
            pb.resetJointState(self.body, j, float(q[j]), float(q_dot[j]), physicsClientId=self.world.client)

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        states = pb.getJointStates(self.body, [0, 1, 2], physicsClientId=self.world.client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def apply(self, tau: ArrayLike) -> None:
        """Carriage forces for the next step: saturated at the modules' limits, viscous friction added."""
        _, q_dot = self.joint_state()
        tau = np.clip(np.asarray(tau, float), -self.robot.force_max, self.robot.force_max)
        self.applied = tau
        pb.setJointMotorControlArray(self.body, [0, 1, 2], pb.TORQUE_CONTROL,
                                     forces=(tau - self.robot.friction * q_dot).tolist(),
                                     physicsClientId=self.world.client)

    def brake(self, on: bool) -> None:
        """The carriages' brakes: a zero-velocity motor as strong as the drives (on), or none (off)."""
        on = bool(on)
        if on != self.braked:  # motor settings persist in pybullet: set on change only
            self.braked = on
            force = self.robot.force_max.tolist() if on else [0.0] * 3
            pb.setJointMotorControlArray(self.body, [0, 1, 2], pb.VELOCITY_CONTROL, targetVelocities=[0.0] * 3,
                                         forces=force, physicsClientId=self.world.client)

    def platform_pose_world(self) -> np.ndarray:
        """F_e in the world: at O_q + R_WORLD_E J^T q, with F_e's constant orientation."""
        q, _ = self.joint_state()
        return make_transform(R_WORLD_E, self.base_position + R_WORLD_E @ self.robot.position(q))


class CylinderTarget:
    """The part to pick: a black cylinder standing on the table, the four white circles on its top centred on
    ``points_world`` (vs_sim.icaro_loop.IcaroScenario's target, in the world), one rigid body of ``mass`` kg.

    The table is a support, not a rendered body (a surface under the part would change what the camera
    sees): a part standing on it is static (mass 0 in pybullet, which costs the physics step nothing,
    where a dynamic part held by a constraint doubled it). ``grasp`` gives it its mass and a fixed
    constraint to the gripper (its weight then loads the platform); ``release`` lets go, and a part
    whose bottom is then within ``SET_DOWN`` above the table's height stands there again, any other falls.
    """

    SET_DOWN = 0.005  # m: a part released this close above the table is set down on it

    def __init__(self, world: SimWorld, points_world: ArrayLike, circle_diameter: float, radius: float = 0.035,
                 height: float = 0.06, mass: float = 0.1) -> None:
        if not (np.isfinite(mass) and mass > 0):
            raise ValueError(f"the part's mass must be positive (kg), got {mass}")
        self.world, self.height = world, float(height)
        points = np.asarray(points_world, float)
        c = world.client
        # its top 0.5 mm under the circles: closer, the renderer's depth buffer mixes the two surfaces
        self._base_below_top = height / 2 + 0.0005
        base = points.mean(axis=0) - [0, 0, self._base_below_top]
        self.table_height = float(base[2] - height / 2)  # of the part's bottom
        body = pb.createVisualShape(pb.GEOM_CYLINDER, radius=radius, length=height, rgbaColor=[0.03, 0.03, 0.03, 1],
                                    specularColor=[0, 0, 0], physicsClientId=c)
        # printed circles: a 0.1 mm disc whose top face is at the circle's point. A thicker one shows its white
        # rim off-axis and moves the centroid outwards (1 mm: up to 1.4 px at the grasp)
        disc = pb.createVisualShape(pb.GEOM_CYLINDER, radius=circle_diameter / 2, length=0.0001,
                                    rgbaColor=[0.97, 0.97, 0.97, 1], specularColor=[0, 0, 0], physicsClientId=c)
        self._points_local = points - base  # the circles' points in the body frame (upright at the start)
        n = len(points)
        self.mass = float(mass)
        lateral = mass * (3 * radius ** 2 + height ** 2) / 12
        self.inertia = [lateral, lateral, mass * radius ** 2 / 2]
        self.body = pb.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=pb.createCollisionShape(
                pb.GEOM_CYLINDER, radius=radius, height=height, physicsClientId=c),
            baseVisualShapeIndex=body, basePosition=base.tolist(),
            linkMasses=[0.0] * n, linkCollisionShapeIndices=[-1] * n, linkVisualShapeIndices=[disc] * n,
            linkPositions=(self._points_local - [0, 0, 0.00005]).tolist(), linkOrientations=[[0, 0, 0, 1]] * n,
            linkInertialFramePositions=[[0, 0, 0]] * n, linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
            linkParentIndices=[0] * n, linkJointTypes=[pb.JOINT_FIXED] * n, linkJointAxis=[[0, 0, 1]] * n,
            physicsClientId=c)
        self.held_by: tuple[int, int] | None = None  # (body, link) of the gripper that holds it
        self._constraint: int | None = None

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The body's position (m) and rotation matrix in the world."""
        position, orientation = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.world.client)
        return np.array(position), np.array(pb.getMatrixFromQuaternion(orientation)).reshape(3, 3)

    @property
    def points_world(self) -> np.ndarray:
        """The four circle centres where the part is now (world, m)."""
        position, R = self.pose()
        return self._points_local @ R.T + position

    @property
    def top_world(self) -> np.ndarray:
        """The centre of the part's top (the circles' centre), world, m."""
        return self.points_world.mean(axis=0)

    def grasp(self, holder: int, link: int) -> None:
        """Held by ``link`` of body ``holder`` as it is placed now."""
        if self.held_by is not None:
            return
        # a body made static keeps no inertia: the solid cylinder's, given with the mass
        pb.changeDynamics(self.body, -1, mass=self.mass, localInertiaDiagonal=self.inertia,
                          physicsClientId=self.world.client)
        self._constraint, self.held_by = self._fix(holder, link), (holder, link)

    def release(self) -> None:
        """Let go: set down on the table if just above it, else falling."""
        if self.held_by is None:
            return
        c = self.world.client
        pb.removeConstraint(self._constraint, physicsClientId=c)
        self._constraint, self.held_by = None, None
        position, R = self.pose()
        if -self.SET_DOWN <= position[2] - self.height / 2 - self.table_height <= self.SET_DOWN:
            yaw = float(np.arctan2(R[1, 0], R[0, 0]))
            position[2] = self.table_height + self.height / 2
            pb.resetBasePositionAndOrientation(self.body, position.tolist(), pb.getQuaternionFromEuler([0, 0, yaw]),
                                               physicsClientId=c)
            pb.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], physicsClientId=c)
            pb.changeDynamics(self.body, -1, mass=0.0, physicsClientId=c)

    def _fix(self, holder: int, link: int) -> int:
        """A fixed constraint that keeps the part where it is relative to ``link`` of ``holder``."""
        c = self.world.client
        position, orientation = pb.getBasePositionAndOrientation(self.body, physicsClientId=c)
        state = pb.getLinkState(holder, link, computeForwardKinematics=True, physicsClientId=c)
        frame = pb.multiplyTransforms(*pb.invertTransform(state[4], state[5]), position, orientation)
        constraint = pb.createConstraint(holder, link, self.body, -1, pb.JOINT_FIXED, [0, 0, 0], frame[0], [0, 0, 0],
                                         parentFrameOrientation=frame[1], physicsClientId=c)
        pb.changeConstraint(constraint, maxForce=1000.0, physicsClientId=c)
        return constraint


class EyeInHandCamera:
    """The camera fixed to the platform: its optical frame at ``position_e`` in F_e, turned by R_e^c."""

    def __init__(self, camera: PinholeCamera, R_e_c: ArrayLike, position_e: ArrayLike) -> None:
        self.camera = camera
        # R_e^c maps F_e vectors to F_c ones: the optical frame's axes in F_e are its rows
        self.T_e_c = make_transform(np.asarray(R_e_c, float).T, position_e)

    def pose_world(self, T_world_e: np.ndarray) -> np.ndarray:
        return T_world_e @ self.T_e_c
