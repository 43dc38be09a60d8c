"""The I.Ca.Ro. vision unit (the seed's NI CVS) as a node: camera/image_raw + camera/camera_info -> features.

Every image is answered on ``features`` (geometry_msgs/PolygonStamped, pixels) with the image's own
header, as the blob detector answers: the four circle centroids in the order p4p_pose reads
(vs_drivers.cvs_unit), or an empty polygon when the target is lost (three circles, merged ones, one cut
by the image border, none) or the frame cannot be looked at (a malformed image, an invalid stamp, no
camera_info yet, an image of another size than the camera_info's). Reasons are counted on
``/diagnostics`` every second.

``backend``: ``ros`` publishes only; ``serial`` also writes every result as a vs_drivers.cvs_link frame
on the port ``serial.port``, as the seed's unit talks to the dSPACE board: a frame per camera frame,
lost ones with their status, ``capture_us`` the image stamp in microseconds since the first image's.
A port that fails is reopened every ``serial.retry`` s; the frames meanwhile are lost (the receiver
sees the gap in the sequence numbers), and the failures are counted.
"""
from __future__ import annotations

import time

import serial

from vs_common.camera_model import PinholeCamera, camera_from_info
from vs_common.diagnostics import DIAGNOSTICS_TOPIC, ERROR, OK, WARN, diagnostic_array
from vs_common.image import ImageFormatError, image_to_numpy
from vs_common.params_util import declare_params, from_prefixed, prefixed_defaults
from vs_common.stamps import stamp_ns
from vs_drivers.cvs_link import CAPTURE_MODULO, CvsEmulator
from vs_drivers.cvs_unit import CVS_BLOBS, KINDS, CvsResult, VisionUnit, distortion_from_info
from vs_perception.blob_detector_node import DETECTABLE
from vs_perception.blobs import BlobParams
from vs_runtime.interfaces import CameraInfo, DiagnosticArray, Image, Point32, Polygon, PolygonStamped
from vs_runtime.ros import Node, QoSProfile, ReliabilityPolicy, run_node

PARAMETERS = {
    **prefixed_defaults(BlobParams, "blobs", **CVS_BLOBS),
    "max_jump": 60.0,  # px between frames beyond which the points are ordered afresh (0: never)
    "reset_after_lost_frames": 5,
    "image_reliable": False,
    "backend": "ros",  # ros | serial
    "serial.port": "",  # the line to the controller, e.g. /dev/ttyUSB0
    "serial.baud": 115200,  # a 45-byte frame takes 3.9 ms; 30 frames/s need more than 9600 (cvs_link)
    "serial.write_timeout": 0.01,  # s: a stalled line costs the image callback about this at most
    "serial.retry": 1.0,  # s between attempts to reopen a failed port
}


class ReopeningPort:
    """A pyserial port for writing that reopens itself: ``write`` raises OSError while it cannot write."""

    def __init__(self, path: str, baud: int, write_timeout_s: float, retry_s: float) -> None:
        if not path:
            raise ValueError("backend serial needs serial.port (the line to the controller, e.g. /dev/ttyUSB0)")
        for name, value in (("serial.write_timeout", write_timeout_s), ("serial.retry", retry_s)):
            if not value > 0:
                raise ValueError(f"parameter {name} must be positive, got {value}")
        self.path, self.baud, self.write_timeout_s, self.retry_s = path, baud, write_timeout_s, retry_s
        self.errors = self.timeouts = 0
        self.last_error = ""
        self._retry_at = 0.0
        try:
            self._port: serial.Serial | None = self._open()
        except (OSError, ValueError) as exc:
            raise RuntimeError(f"cannot open the CVS serial port {path}: {exc}") from exc

    def _open(self) -> serial.Serial:
        return serial.Serial(self.path, baudrate=self.baud, write_timeout=self.write_timeout_s)

    @property
    def is_open(self) -> bool:
        return self._port is not None

    def write(self, data: bytes) -> int | None:
        if self._port is None:
            if time.monotonic() < self._retry_at:
                raise OSError(f"{self.path} is closed after: {self.last_error}")
            try:
                self._port = self._open()
            except (OSError, ValueError) as exc:
                self._failed(exc)
                raise OSError(f"cannot reopen {self.path}: {exc}") from exc
        try:
            return self._port.write(data)
        except serial.SerialTimeoutException:
            # pyserial raises it even after a whole write that took longer than the timeout (the process was
            # preempted): a slow line, not a failed port, and what did not go out is a frame cut short
            self.timeouts += 1
            return None
        except OSError as exc:  # pyserial's SerialException is an OSError
            self._port.close()
            self._port = None
            self._failed(exc)
            raise

    def _failed(self, exc: Exception) -> None:
        self.errors += 1
        self.last_error = f"{type(exc).__name__}: {exc}"
        self._retry_at = time.monotonic() + self.retry_s

    def close(self) -> None:
        if self._port is not None:
            self._port.close()
            self._port = None


class Cvs(Node):
    def __init__(self) -> None:
        super().__init__("cvs")
        p = declare_params(self, PARAMETERS)
        if p["backend"] not in ("ros", "serial"):
            raise ValueError(f"parameter backend must be 'ros' or 'serial', got {p['backend']!r}")
        self.unit = VisionUnit(from_prefixed(BlobParams, "blobs", p), p["max_jump"] if p["max_jump"] > 0 else None,
                               p["reset_after_lost_frames"])
        self.port: ReopeningPort | None = None
        self.link: CvsEmulator | None = None
        if p["backend"] == "serial":
            self.port = ReopeningPort(p["serial.port"], p["serial.baud"], p["serial.write_timeout"], p["serial.retry"])
            self.link = CvsEmulator(self.port)
        self.camera: PinholeCamera | None = None
        self.distortion = None
        self.first_stamp_ns: int | None = None
        self.counts = dict.fromkeys(("frames", *KINDS, "bad_camera_info", "frames_sent", "send_errors"), 0)
        self.busy_s = 0.0
        self.last: CvsResult | None = None
        reliable = ReliabilityPolicy.RELIABLE if p["image_reliable"] else ReliabilityPolicy.BEST_EFFORT
        self.pub = self.create_publisher(PolygonStamped, "features", 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.create_subscription(CameraInfo, "camera/camera_info", self.on_camera_info, 10)
        self.create_subscription(Image, "camera/image_raw", self.on_image, QoSProfile(depth=1, reliability=reliable))
        self.create_timer(1.0, self.report)
        self.get_logger().info(f"vision unit: backend {p['backend']}"
                               + (f" on {self.port.path} at {self.port.baud} baud" if self.port else ""))

    def on_camera_info(self, msg: CameraInfo) -> None:
        try:
            camera, distortion = camera_from_info(msg), distortion_from_info(msg)
        except ValueError as exc:
            self.counts["bad_camera_info"] += 1
            self.get_logger().error(f"refused camera_info (the last good one stays): {exc}", throttle_duration_sec=2.0)
            return
        self.camera, self.distortion = camera, distortion

    def on_image(self, msg: Image) -> None:
        start = time.perf_counter()
        self.counts["frames"] += 1
        capture_ns = None
        try:
            capture_ns = stamp_ns(msg.header.stamp)
            result = self.look(msg)
        except ValueError as exc:  # ImageFormatError, an invalid stamp, an array find_blobs cannot take
            result = self.unit.fault(str(exc))
        self.counts[result.kind] += 1
        if not result.ok:
            self.get_logger().warning(f"target lost: {result.reason}", throttle_duration_sec=2.0)
        self.last = result
        polygon = Polygon(points=[Point32(x=float(u), y=float(v), z=0.0) for u, v in result.points])
        self.pub.publish(PolygonStamped(header=msg.header, polygon=polygon))
        if self.link is not None:
            self.send(result, capture_ns)
        self.busy_s += time.perf_counter() - start

    def look(self, msg: Image) -> CvsResult:
        if self.camera is None:
            return self.unit.fault("no camera_info yet")
        if msg.encoding not in DETECTABLE:
            raise ImageFormatError(f"encoding {msg.encoding!r}: the unit takes {list(DETECTABLE)}")
        return self.unit.process(image_to_numpy(msg), self.camera, self.distortion)

    def send(self, result: CvsResult, capture_ns: int | None) -> None:
        if self.first_stamp_ns is None:
            self.first_stamp_ns = capture_ns
        origin = self.first_stamp_ns or 0
        # a frame under an invalid stamp still goes out (as a camera fault), timed as the first one
        capture_us = ((origin if capture_ns is None else capture_ns) - origin) // 1000 % CAPTURE_MODULO
        try:
            self.link.send(result.points.tolist(), result.status, capture_us)
            self.counts["frames_sent"] += 1
        except OSError as exc:
            self.counts["send_errors"] += 1
            self.get_logger().error(f"CVS frame not sent: {exc}", throttle_duration_sec=2.0)

    def report(self) -> None:
        if self.port is not None and not self.port.is_open:
            level, message = ERROR, f"serial port {self.port.path} closed: {self.port.last_error}"
        elif self.last is None:
            level, message = WARN, "no image yet"
        else:
            level, message = (OK, "tracking") if self.last.ok else (WARN, self.last.reason)
        values = {**self.counts, "mean_ms": f"{1000 * self.busy_s / max(self.counts['frames'], 1):.2f}"}
        if self.port is not None:
            values |= {"port": self.port.path, "port_errors": self.port.errors, "write_timeouts": self.port.timeouts,
                       "last_port_error": self.port.last_error}
        self.diag_pub.publish(diagnostic_array(self.get_clock().now().to_msg(), f"{self.get_name()}: vision unit",
                                               level, message, values))

    def destroy_node(self) -> None:
        if self.port is not None:
            self.port.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(Cvs, args)


if __name__ == "__main__":
    raise SystemExit(main())
