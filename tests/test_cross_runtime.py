"""One graph on two runtimes, as a ROS 2 machine beside a machine without ROS 2 has it.

rclpy (Fast DDS) nodes and embedded-runtime (Cyclone DDS) nodes share topics both ways: images,
camera_info, /tf, /diagnostics and e_stop cross, and MARCO's lockstep loop converges with its
perception on one runtime and its control on the other.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from graph_helpers import OutputWatcher, ROOT, private_env, vs_command
from marco_helpers import NS, marco_graph, run_summary, wait_sim_time

pytestmark = pytest.mark.graph

RUNTIMES = ["dds", "rclpy"]


class TwoRuntimes:
    """This process on both runtimes at once: an rclpy node and an embedded node, spun in turn."""

    def __init__(self) -> None:
        import rclpy

        from vs_runtime import embedded

        self.rclpy, self.embedded = rclpy, embedded
        rclpy.init(args=[])
        embedded.init(args=[])
        self.nodes = {"rclpy": rclpy.create_node("cross_rclpy"), "dds": embedded.Node("cross_dds")}

    def message(self, runtime: str, name: str) -> type:
        from vs_runtime.embedded import messages
        from vs_runtime.interfaces import MESSAGES, rclpy_message

        return (messages.get_message if runtime == "dds" else rclpy_message)(MESSAGES[name])

    def qos(self, runtime: str, latched: bool = False):
        mod = self.rclpy.qos if runtime == "rclpy" else self.embedded
        durability = mod.DurabilityPolicy.TRANSIENT_LOCAL if latched else mod.DurabilityPolicy.VOLATILE
        return mod.QoSProfile(depth=1 if latched else 10, reliability=mod.ReliabilityPolicy.RELIABLE,
                              durability=durability)

    def subscribe(self, runtime: str, msg_name: str, topic: str, latched: bool = False) -> list:
        got: list = []
        self.nodes[runtime].create_subscription(self.message(runtime, msg_name), topic, got.append,
                                                self.qos(runtime, latched))
        return got

    def spin_until(self, predicate, timeout: float, what: str, every=None) -> None:
        end = time.monotonic() + timeout
        while not predicate():
            assert time.monotonic() < end, f"not within {timeout} s: {what}"
            if every is not None:
                every()
            self.rclpy.spin_once(self.nodes["rclpy"], timeout_sec=0.01)
            self.embedded.spin_once(self.nodes["dds"], timeout_sec=0.01)

    def close(self) -> None:
        self.nodes["rclpy"].destroy_node()
        self.nodes["dds"].destroy_node()
        self.rclpy.try_shutdown()
        self.embedded.try_shutdown()


def _start(env: dict, runtime: str, *args: str):
    import subprocess

    proc = subprocess.Popen(vs_command("run", *args), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            env=dict(env, VS_RUNTIME=runtime))
    return proc, OutputWatcher(proc)


def _values(diag_array) -> dict[str, str]:
    return {kv.key: kv.value for status in diag_array.status for kv in status.values}


@pytest.mark.parametrize("sim_runtime", RUNTIMES, ids=lambda r: f"sim_on_{r}")
def test_images_tf_diagnostics_and_e_stop_cross_between_the_runtimes(monkeypatch, sim_runtime):
    other = "rclpy" if sim_runtime == "dds" else "dds"
    env = private_env()
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
        monkeypatch.setenv(key, env[key])
    blobs = str(ROOT / "config" / "blobs_sim.yaml")
    marco = [str(ROOT / "config" / f) for f in ("marco.yaml", "marco_sim.yaml")]
    procs = []
    hand = TwoRuntimes()
    try:
        # the sim on one runtime, its lockstep answer (features) from a detector on the other
        procs.append(_start(env, sim_runtime, "vs_sim", "sim", "--ros-args", "-r", "__ns:=/cross", "--params-file", blobs))
        procs.append(_start(env, other, "vs_perception", "blob_detector", "--ros-args", "-r", "__ns:=/cross",
                            "--params-file", blobs))
        # a driver on the sim's runtime, its e_stop from the other
        procs.append(_start(env, sim_runtime, "vs_drivers", "pioneer_driver", "--ros-args", "-r", "__ns:=/cross",
                            "--params-file", marco[0], "--params-file", marco[1], "-p", "use_sim_time:=false"))
        seen = {(rt, name): hand.subscribe(rt, msg, topic)
                for rt in (other,)
                for name, msg, topic in (("image", "Image", "/cross/camera/image_raw"),
                                         ("info", "CameraInfo", "/cross/camera/camera_info"),
                                         ("tf", "TFMessage", "/tf"), ("diag", "DiagnosticArray", "/diagnostics"))}
        features = hand.subscribe(sim_runtime, "PolygonStamped", "/cross/features")
        diag_back = hand.subscribe(sim_runtime, "DiagnosticArray", "/diagnostics")
        hand.spin_until(lambda: all(len(v) >= 5 for v in seen.values()) and len(features) >= 5, 60.0,
                        f"images, camera_info, /tf and /diagnostics from {sim_runtime} on {other}, and features back; "
                        f"got { {k[1]: len(v) for k, v in seen.items()} }, {len(features)} features")
        image = seen[(other, "image")][-1]
        assert (image.width, image.height, image.encoding) == (640, 480, "rgb8")
        assert len(image.data) == 640 * 480 * 3 and np.frombuffer(image.data, np.uint8).std() > 1.0
        assert seen[(other, "info")][-1].k[0] == pytest.approx(579.41)
        assert any(t.child_frame_id for m in seen[(other, "tf")] for t in m.transforms)
        assert len(features[-1].polygon.points) == 4  # the detector on the other runtime saw the target
        hand.spin_until(lambda: any(s.name.startswith("blob_detector") for m in diag_back for s in m.status), 10.0,
                        f"the detector's /diagnostics from {other} on {sim_runtime}")

        def driver_e_stops() -> int:
            stops = [_values(m).get("e_stops") for m in seen[(other, "diag")]
                     if any("pioneer" in s.name for s in m.status) and "e_stops" in _values(m)]
            return int(stops[-1]) if stops else -1

        hand.spin_until(lambda: driver_e_stops() == 0, 15.0, "the driver reports, not stopped")
        # a latched e_stop from the other runtime, as a supervisor publishes it
        pub = hand.nodes[other].create_publisher(hand.message(other, "Bool"), "/cross/e_stop", hand.qos(other, latched=True))
        pub.publish(hand.message(other, "Bool")(data=True))
        hand.spin_until(lambda: driver_e_stops() == 1, 10.0, f"the {sim_runtime} driver hears the {other} e_stop")
        for proc, watch in procs:
            assert proc.poll() is None, watch.text()
    finally:
        hand.close()
        for proc, _ in procs:
            proc.terminate()
        for proc, watch in procs:
            proc.wait(10)
            assert "Traceback" not in watch.text(), watch.text()


@pytest.mark.parametrize("perception", RUNTIMES, ids=lambda r: f"perception_on_{r}")
def test_marco_converges_with_perception_and_control_on_different_runtimes(tmp_path, monkeypatch, perception):
    control = "rclpy" if perception == "dds" else "dds"
    node_env = {"sim": perception, "blob_detector": perception, "marco_kinematics": control, "pioneer_driver": control}
    with marco_graph(tmp_path, monkeypatch, duration=240.0, node_env={k: {"VS_RUNTIME": v} for k, v in node_env.items()}) \
            as (launcher, node, bag):
        wait_sim_time(node, 16.0, timeout=220)
        t_stop = node.sim_time
        launcher.request_stop()
    from vs_tools.bag_analysis import load_servo_log

    log = load_servo_log(bag, NS)
    assert len(log.t) > 100, launcher.log_text[-3000:]
    assert len(log.lost_t) == 0, f"pattern lost at {log.lost_t[:5]}"
    final = log.error[(log.t > t_stop - 1.0) & (log.t <= t_stop)].mean(axis=0)
    assert final.max() < 1.0, (f"final per-point error {final.max():.3f} px (start {log.error_norm[0]:.1f} px); "
                               + run_summary(log, launcher.log_text))
