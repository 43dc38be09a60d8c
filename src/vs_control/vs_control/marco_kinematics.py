"""Kinematics of MARCO: a Pioneer 2 DX base with a Sony EVI pan/tilt camera (seed 000, section 2).

Chain (seed 2.1-2.4): M_W^c = M_W^r(x, y, theta) M_r^pan(pan) M_pan^tilt(tilt) M_tilt^c.

* World S_W: z up.  Robot S_r: origin on the wheel axle midpoint at height r,
  x forward, z up; theta (the seed's theta_1) is its heading about z_W.
* Pan S_pan: DH frame at (DX, 0, h) in S_r; pan (theta_2) rotates about z_r,
  positive to the left (counter-clockwise seen from above).
* Tilt S_tilt: same origin; tilt (theta_3) rotates about z_pan (the robot's
  left axis at zero pan), positive looking *down*.  x_tilt is the line of sight.
* Camera S_c: origin at (b0, a0, h0) in S_tilt (b0 along the line of sight, a0
  to the left, h0 up at zero tilt); axes x_c = -y_tilt (right), y_c = -z_tilt
  (down), z_c = x_tilt (forward): the standard optical frame used by
  :mod:`vs_control.interaction`.

Joint velocities are ``(v, w1, w2, w3)``: base forward speed (m/s), base yaw
rate, pan rate, tilt rate (rad/s).  The base is a unicycle (seed eq. 1).
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Mapping

import numpy as np
from numpy.typing import ArrayLike

from vs_control.joint_mapping import followed, joint_rates, scale_to_limits


@dataclass(frozen=True)
class MarcoParams:
    """Geometry (metres) and limits (m/s, rad/s, rad) of MARCO.

    Defaults are a Pioneer 2 DX carrying an EVI-D30/D31 on its top plate:

    * r = 0.0825: half the 16.5 cm drive-wheel diameter quoted for the
      Pioneer 2-DX (ActivMedia spec sheet; not re-read here).  Consistent with
      ARIA's robot parameters (ArRobotTypes.cpp): DistConvFactor 0.84 mm/tick
      for "p2dx" against 0.969 for "p2de", whose wheels are 19 cm, with the
      same encoders: 0.84 / 0.969 * 19 cm = 16.5 cm.
    * dx, h, b0, a0, h0: not given by the seed ("obtained by calibration of the
      neck-eye system").  Estimates: pan axis 13 cm ahead of the axle (ARIA puts
      the P2-DX front 21 cm ahead of the turning centre), top plate about 23 cm
      above the floor plus about 6 cm from the EVI's base to its tilt axis, optical
      centre about 4 cm ahead of and 1.5 cm above the tilt axis, on the
      centre line.  Calibrate before trusting them.
    * pan range +-100 deg, tilt range +-25 deg: EVI-D30/D31 absolute position
      limits (Sony EVI-D70 Technical Manual, "D30/D31 mode").
    * pan rate 80 deg/s, tilt rate 50 deg/s: fastest EVI-D30/D31 speed codes 18h
      and 14h (Sony EVI-D100 Technical Manual, pan/tilt speed table, D30/D31 mode).
    * v_max 0.5 m/s, w_max 1.0 rad/s: operating limits chosen for a 60 ms loop.
      The firmware's absolute caps are far higher (ARIA "p2dx":
      AbsoluteMaxVelocity 2200 mm/s, AbsoluteMaxRVelocity 500 deg/s).
    * v_accel_max 0.3 m/s^2, w_accel_max 1.75 rad/s^2: how fast ARCOS ramps the
      wheels to a new speed (its defaults TransAccel 300 mm/s^2, RotAccel
      100 deg/s^2). The head reaches a commanded speed within one VISCA command,
      so its joints have no such limit here (:attr:`acceleration_limits`).
    """

    dx: float = 0.13
    h: float = 0.21
    r: float = 0.0825
    a0: float = 0.0
    b0: float = 0.04
    h0: float = 0.015
    v_max: float = 0.5
    w_max: float = 1.0
    pan_rate_max: float = float(np.radians(80.0))
    tilt_rate_max: float = float(np.radians(50.0))
    v_accel_max: float = 0.3
    w_accel_max: float = 1.75
    pan_min: float = float(np.radians(-100.0))
    pan_max: float = float(np.radians(100.0))
    tilt_min: float = float(np.radians(-25.0))
    tilt_max: float = float(np.radians(25.0))

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not np.isfinite(value):
                raise ValueError(f"MARCO parameter {f.name} must be finite, got {value}")
        if self.r <= 0:
            raise ValueError(f"wheel radius r must be positive, got {self.r}")
        for name in ("v_max", "w_max", "pan_rate_max", "tilt_rate_max", "v_accel_max", "w_accel_max"):
            if getattr(self, name) <= 0:
                raise ValueError(f"limit {name} must be positive, got {getattr(self, name)}")
        if not (self.pan_min < self.pan_max and self.tilt_min < self.tilt_max):
            raise ValueError("joint ranges must satisfy pan_min < pan_max and tilt_min < tilt_max")

    @classmethod
    def from_parameters(cls, parameters: Mapping[str, float]) -> "MarcoParams":
        """Build from flat ROS 2 parameter names, as in ``config/marco.yaml``.

        Geometry is read from ``kinematics.<field>`` and limits from
        ``limits.<field>``; names not given keep their defaults.
        """
        values = {}
        for f in fields(cls):
            key = f"{'kinematics' if f.name in _GEOMETRY else 'limits'}.{f.name}"
            if key in parameters:
                values[f.name] = float(parameters[key])
        return cls(**values)

    @classmethod
    def parameter_defaults(cls) -> dict[str, float]:
        """The flat ROS 2 parameter names of :meth:`from_parameters` and their defaults."""
        return {f"{'kinematics' if f.name in _GEOMETRY else 'limits'}.{f.name}": f.default for f in fields(cls)}

    @property
    def velocity_limits(self) -> np.ndarray:
        """Limits of (v, w1, w2, w3)."""
        return np.array([self.v_max, self.w_max, self.pan_rate_max, self.tilt_rate_max])

    @property
    def acceleration_limits(self) -> np.ndarray:
        """Limits of the rates of change of (v, w1, w2, w3): the head's are unbounded (see the class doc)."""
        return np.array([self.v_accel_max, self.w_accel_max, np.inf, np.inf])


_GEOMETRY = ("dx", "h", "r", "a0", "b0", "h0")


class MarcoKinematics:
    """Forward kinematics and the camera-frame Jacobian of MARCO."""

    def __init__(self, params: MarcoParams | None = None) -> None:
        self.params = params or MarcoParams()

    # --- the chain of section 2 -------------------------------------------------
    def base_transform(self, x: float, y: float, theta: float) -> np.ndarray:
        """M_W^r (seed 2.1): robot frame in the world."""
        c, s = np.cos(theta), np.sin(theta)
        return np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, self.params.r], [0, 0, 0, 1.0]])

    def pan_transform(self, pan: float) -> np.ndarray:
        """M_r^pan (seed 2.2): Rz(pan) Rx(-90 deg) at (DX, 0, h)."""
        c, s = np.cos(pan), np.sin(pan)
        return np.array([[c, 0, -s, self.params.dx], [s, 0, c, 0], [0, -1, 0, self.params.h], [0, 0, 0, 1.0]])

    @staticmethod
    def tilt_transform(tilt: float) -> np.ndarray:
        """M_pan^tilt (seed 2.3): Rz(tilt) Rx(+90 deg)."""
        c, s = np.cos(tilt), np.sin(tilt)
        return np.array([[c, 0, s, 0], [s, 0, -c, 0], [0, 1, 0, 0], [0, 0, 0, 1.0]])

    def camera_transform(self) -> np.ndarray:
        """M_tilt^c (seed 2.4): optical frame in the tilt frame."""
        p = self.params
        return np.array([[0, 0, 1, p.b0], [-1, 0, 0, p.a0], [0, -1, 0, p.h0], [0, 0, 0, 1.0]])

    def camera_pose(self, x: float, y: float, theta: float, pan: float, tilt: float) -> np.ndarray:
        """M_W^c (seed 2.5): 4x4 pose of the camera optical frame in the world.

        Args: base position x, y (m) and heading theta (rad); pan, tilt (rad).
        """
        q = np.array([x, y, theta, pan, tilt], dtype=float)
        if not np.all(np.isfinite(q)):
            raise ValueError(f"configuration must be finite, got {q.tolist()}")
        return (self.base_transform(x, y, theta) @ self.pan_transform(pan)
                @ self.tilt_transform(tilt) @ self.camera_transform())

    # --- differential kinematics (seed 2.6-2.8) ------------------------------------
    def jacobian(self, pan: float, tilt: float) -> np.ndarray:
        """J^(Sc): (v, w1, w2, w3) -> camera twist (vx, vy, vz, wx, wy, wz) in the camera frame, 6x4.

        Derivation, everything in camera coordinates (s2 = sin pan, c3 = cos tilt, ...):
        the yaw axis z_W is (0, -c3, -s3), the tilt axis z_pan is -x_c = (-1, 0, 0),
        the robot's forward axis is (s2, -s3 c2, c3 c2), the pan/tilt centre seen
        from the camera is -d with d = (-a0, -h0, b0), and the robot origin is
        -(P + d) with P = (DX, 0, h) in camera coordinates.  A joint rotating at
        rate w about axis k through point o moves the camera at w k x (p_c - o).

        The seed's printed J^(Sc) disagrees in two ways; the derivation wins
        (tests/test_marco_kinematics.py checks this J against finite differences
        of camera_pose and pins down both differences):
        * its Omega_tilt/W = (0, w3, w1 + w2) takes the tilt axis as the world y
          axis; it is (-sin(th1+th2), cos(th1+th2), 0).  Hence its column J4
          depends on the heading th1, which a camera-frame Jacobian cannot.
        * its rows are expressed in the axes (-y_c, -z_c, x_c), i.e. rotated by
          R_tilt^c instead of (R_tilt^c)^-1, while its interaction matrix uses
          the optical frame (x_c, y_c, z_c).  Its J1..J3 equal the rows of this J
          permuted that way.
        """
        if not (np.isfinite(pan) and np.isfinite(tilt)):
            raise ValueError(f"pan and tilt must be finite, got {pan}, {tilt}")
        p = self.params
        s2, c2, s3, c3 = np.sin(pan), np.cos(pan), np.sin(tilt), np.cos(tilt)
        yaw_axis = np.array([0.0, -c3, -s3])
        tilt_axis = np.array([-1.0, 0.0, 0.0])
        forward = np.array([s2, -s3 * c2, c3 * c2])
        d = np.array([-p.a0, -p.h0, p.b0])
        P = np.array([p.dx * s2, -p.dx * s3 * c2 - p.h * c3, p.dx * c3 * c2 - p.h * s3])
        J = np.zeros((6, 4))
        J[:3, 0] = forward
        J[:3, 1] = np.cross(yaw_axis, P + d)
        J[3:, 1] = yaw_axis
        J[:3, 2] = np.cross(yaw_axis, d)
        J[3:, 2] = yaw_axis
        J[:3, 3] = np.cross(tilt_axis, d)
        J[3:, 3] = tilt_axis
        return J

    def joint_velocities(self, camera_twist: ArrayLike, pan: float, tilt: float) -> np.ndarray:
        """(v, w1, w2, w3) = J^+ T (seed section 4): least-squares joint rates for a camera twist.

        J has rank 4 (for DX != 0), so a 6-D twist is in general only reached
        in the least-squares sense, with linear and angular rows weighted alike
        as in the seed.
        """
        T = np.asarray(camera_twist, dtype=float)
        if T.shape != (6,) or not np.all(np.isfinite(T)):
            raise ValueError(f"camera_twist must be a finite (6,) vector, got {T}")
        return joint_rates(self.jacobian(pan, tilt), T).q_dot

    def scale_to_limits(self, joint_velocities: ArrayLike) -> np.ndarray:
        """Scale (v, w1, w2, w3) uniformly so that every component is within its limit.

        Uniform scaling keeps the direction of the command, so the image
        trajectory is the same, only slower (clipping each axis would not).
        """
        return scale_to_limits(joint_velocities, self.params.velocity_limits)[0]


def faded_axis_gains(axis_gains: ArrayLike, error: ArrayLike, fade: float) -> np.ndarray:
    """The camera axis gains for this frame: ``axis_gains`` while the largest feature error is ``fade`` or
    more (pixels), falling linearly to all ones (the plain law) as it goes to zero; ``fade = 0``: no fading.

    The gains steer MARCO's heading (tests/test_marco_redundancy.py) while the camera still has a way to
    come; at the goal they would only amplify image noise along the direction L J hardly sees, base yaw
    against pan (sigma_min 5.2e-4 of sigma_max): in the pybullet graph, constant gains [6, 1, 1, 1, 1, 1]
    kept a 1-5 px limit cycle of base against pan there.
    """
    gains = np.asarray(axis_gains, dtype=float)
    e = np.asarray(error, dtype=float)
    if gains.shape != (6,) or not np.all(np.isfinite(gains)) or not np.all(np.isfinite(e)):
        raise ValueError(f"axis gains (6) and error must be finite, got {gains.tolist()}, {e.tolist()}")
    if not (np.isfinite(fade) and fade >= 0):
        raise ValueError(f"fade must be finite and >= 0 px, got {fade}")
    if fade == 0:
        return gains
    share = min(1.0, float(np.max(np.abs(e), initial=0.0)) / fade)
    return 1.0 + (gains - 1.0) * share


def current_rates(reported: ArrayLike, base_report_age: float, head_report_age: float, command: ArrayLike,
                  command_age: float, params: MarcoParams | None = None) -> np.ndarray:
    """(v, w1, w2, w3) now, from the rates last reported (odom: base; joint_states: head) and the command the
    robot has followed since; ages in s before now.

    A driver reports at its own rate: pioneer_driver at 20 Hz against a frame every 60 ms, and in the graph
    its reports are 0-50 ms old when a frame is answered (ages from their stamps, not their arrival). Since
    a report, or since the command if that came later, the base has ramped toward the command at its
    accelerations; the head reaches a command at once, so its report is the truth unless it is older than
    the command (a head the driver holds still is then seen as held). Ramped from the report as if it were
    current, the base was given a speed it had already reached while the head was not held back with it,
    and in the pybullet graph base and pan swung against each other (the image up to 176 px sideways).
    """
    p = params or MarcoParams()
    ages = np.array([base_report_age, head_report_age, command_age], dtype=float)
    if not np.all(np.isfinite(ages)):
        raise ValueError(f"ages must be finite, got {ages.tolist()}")
    base_since = max(0.0, min(base_report_age, command_age))
    head_since = max(0.0, head_report_age - command_age)
    return followed(reported, command, p.acceleration_limits, [base_since] * 2 + [head_since] * 2)
