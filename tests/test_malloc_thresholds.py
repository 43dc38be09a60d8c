"""Node processes keep image-sized buffers in the heap (vs_runtime.transport.pin_malloc_thresholds).

Each case runs in a fresh interpreter, since glibc's thresholds are process-wide and this one's are
whatever pytest left them. The probe asks glibc for a block the size of a 768x576 rgb8 image and
reads from mallinfo2 whether it came as a new mapping (glibc's default for a block this big in a
fresh process) or from the heap (pinned thresholds).
"""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

PROBE = """
import ctypes

class MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
                 "keepcost")]

libc = ctypes.CDLL(None)
libc.mallinfo2.restype = MallInfo2
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
{setup}
mapped = libc.mallinfo2().hblks
image = libc.malloc(768 * 576 * 3)
mapped = libc.mallinfo2().hblks - mapped
libc.free(image)
print("mapped" if mapped else "heap")
"""

RCLPY_NODE = "import vs_runtime.ros"
EMBEDDED_NODE = "from vs_runtime import ros\nros.init(args=[])\nassert ros.RUNTIME == 'dds'"


def where_an_image_goes(setup: str, **env: str) -> str:
    environ = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run([sys.executable, "-c", PROBE.format(setup=setup)], env={**environ, **env},
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()[-1]


@pytest.fixture(scope="module", autouse=True)
def glibc_with_mallinfo2():
    import ctypes

    if not hasattr(ctypes.CDLL(None), "mallinfo2"):
        pytest.skip("not glibc >= 2.33: no mallinfo2 to read the allocator's state with")


def test_without_the_runtime_glibc_maps_an_image_sized_block_so_the_probe_can_tell():
    assert where_an_image_goes("") == "mapped"


@pytest.mark.parametrize("runtime, setup", [("rclpy", RCLPY_NODE), ("dds", EMBEDDED_NODE)])
def test_a_node_process_takes_an_image_sized_block_from_its_heap(runtime, setup):
    assert where_an_image_goes(setup, VS_RUNTIME=runtime) == "heap"


@pytest.mark.parametrize("variable", ["MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_"])
def test_a_user_who_tunes_glibc_keeps_their_setting(variable):
    # either variable fixes glibc's mmap threshold at its 128 KiB default or the user's value (no longer
    # adaptive): left so, an image-sized block is a mapping again
    assert where_an_image_goes(RCLPY_NODE, VS_RUNTIME="rclpy", **{variable: "65536"}) == "mapped"


def test_pinning_says_whether_it_pinned():
    from vs_runtime.transport import pin_malloc_thresholds

    assert pin_malloc_thresholds({"MALLOC_MMAP_THRESHOLD_": "65536"}) is False
    assert pin_malloc_thresholds({"MALLOC_TRIM_THRESHOLD_": "0"}) is False
