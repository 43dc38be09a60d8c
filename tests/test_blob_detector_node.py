"""The blob detector node against hostile images: each is refused with a reason, answered, and the node lives on."""
from __future__ import annotations

import subprocess
import time

import cv2
import numpy as np
import pytest

from graph_helpers import OutputWatcher, spin_until, vs_command

NS = "/hostile"


def _pattern() -> np.ndarray:
    """A white mono8 frame with four dark discs at the corners of a square: a pattern the detector finds."""
    image = np.full((240, 320), 255, np.uint8)
    for x, y in ((110, 70), (210, 70), (210, 170), (110, 170)):
        cv2.circle(image, (x, y), 14, 0, -1)
    return image


def _hostile(Image) -> list[tuple[str, object]]:
    """(what, message) of images a faulty camera driver or an attacker might send."""
    def image(**fields):
        msg = Image(height=240, width=320, encoding="mono8", step=320, data=bytes(320 * 240))
        for key, value in fields.items():
            setattr(msg, key, value)
        return msg

    return [
        ("mono16, valid", image(encoding="mono16", step=640, data=bytes(640 * 240))),
        ("32FC1, valid", image(encoding="32FC1", step=1280, data=bytes(1280 * 240))),
        ("unknown encoding", image(encoding="yuv422_yuy2")),
        ("truncated data", image(data=bytes(320 * 100))),
        ("zero-sized", image(height=0, width=0, step=0, data=b"")),
        ("step shorter than a row", image(step=100)),
        ("size disagrees with data", image(height=480)),
    ]


def test_hostile_images_are_refused_answered_and_the_next_good_one_is_detected(start_node):
    from vs_common.image import numpy_to_image
    from vs_runtime.interfaces import DiagnosticArray, Image, PolygonStamped
    from vs_runtime.ros import Node, init, try_shutdown

    proc = subprocess.Popen(vs_command("run", "vs_perception", "blob_detector", "--ros-args", "-r", f"__ns:={NS}"),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=start_node.env)
    start_node.procs.append(proc)
    watch = OutputWatcher(proc)
    init(args=[])
    node = Node("hostile_camera")
    try:
        pub = node.create_publisher(Image, f"{NS}/camera/image_raw", 10)
        answers: dict[int, int] = {}
        node.create_subscription(PolygonStamped, f"{NS}/features",
                                 lambda m: answers.__setitem__(m.header.stamp.sec, len(m.polygon.points)), 10)
        counts: dict[str, str] = {}
        node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: counts.update(
            {kv.key: kv.value for s in m.status if s.name.startswith("blob_detector") for kv in s.values}), 10)
        spin_until(node, lambda: pub.get_subscription_count() > 0, 30.0, "the detector subscribes", context=watch.text)

        def send(msg, what: str) -> None:
            """Publish until answered: the first samples after a match may reach a reader not yet matched back."""
            sent = []

            def again() -> None:
                if not sent or time.monotonic() - sent[-1] > 0.5:
                    pub.publish(msg)
                    sent.append(time.monotonic())
            spin_until(node, lambda: msg.header.stamp.sec in answers, 10.0, f"an answer to the {what} image",
                       every=again, context=watch.text)

        cases = _hostile(Image)
        for sec, (what, msg) in enumerate(cases, start=1):
            msg.header.stamp.sec = sec
            send(msg, what)
            assert answers[sec] == 0, f"{what}: features from an image that has none"
        good = numpy_to_image(_pattern(), "mono8")
        good.header.stamp.sec = 100
        send(good, "good")
        assert answers[100] == 4, watch.text()
        spin_until(node, lambda: int(counts.get("bad_images", 0)) >= len(cases), 5.0,  # repeats count too
                   f"every refusal counted on /diagnostics (last: {counts})")
        assert proc.poll() is None and "Traceback" not in watch.text(), watch.text()
        assert "a callback failed" not in watch.text(), "a refusal must be the node's own, not the spin loop's"
    finally:
        node.destroy_node()
        try_shutdown()
