"""The transport settings the project ships, applied to every node process before its first participant.

Large images need them between processes (config/fastdds.xml says why for each setting), and a user
must not have to set them by hand: ``vs_runtime.ros`` calls :func:`apply_profiles` and
:func:`pin_malloc_thresholds` before rclpy starts, the embedded runtime the latter at ``init``.
A setting the user makes wins: their variable is left as it is.
"""
from __future__ import annotations

import os
from importlib import resources

# glibc's mallopt parameters (malloc.h), and the values pinned: far above one stereo pair of images
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
MMAP_THRESHOLD = 32 << 20
TRIM_THRESHOLD = 256 << 20

# Fast DDS 2.x (Jazzy's 2.14) reads the first, 3.x the second: both are set, so either finds our file
FASTDDS_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def profile_path(name: str) -> str:
    """Path of a shipped configuration file (``fastdds.xml``, ``cyclonedds.xml``)."""
    return str(resources.files("vs_runtime").joinpath("config", name))


def apply_profiles(environ: os._Environ | dict = os.environ) -> dict[str, str]:
    """Point Fast DDS (and rmw_cyclonedds_cpp, where chosen) at our files unless the user named their own.

    Returns what it set, for logs and tests.
    """
    applied = {}
    if not any(environ.get(var) for var in FASTDDS_VARS):
        applied.update(dict.fromkeys(FASTDDS_VARS, profile_path("fastdds.xml")))
    if environ.get("RMW_IMPLEMENTATION") == "rmw_cyclonedds_cpp" and not environ.get("CYCLONEDDS_URI"):
        applied["CYCLONEDDS_URI"] = "file://" + profile_path("cyclonedds.xml")
    environ.update(applied)
    return applied


def pin_malloc_thresholds(environ: os._Environ | dict = os.environ) -> bool:
    """Keep glibc from mapping and unmapping a fresh block for every image-sized buffer.

    A received image is copied into new buffers on its way to Python (the middleware's sample, the
    message's array), a published one on its way out. glibc serves a block of ~1 MiB by mmap until its
    adaptive threshold has risen, and trims its heap as soon as a couple of them are freed, so those
    buffers are new pages, faulted in and zeroed, image after image. Pinned thresholds keep them in the
    heap for the next image: the MARCO graph's camera -> cmd_vel went from 11.5 to 8.8 ms median on
    rclpy (bench/bench_marco_latency.py), an image's receiving CPU from 4.4 to 1.7 ms
    (bench/bench_transport.py --fixed-malloc). The cost is a heap that keeps up to TRIM_THRESHOLD
    of freed memory for reuse instead of returning it.

    Returns whether they were pinned: not where the user tunes glibc (MALLOC_MMAP_THRESHOLD_ or
    MALLOC_TRIM_THRESHOLD_, which glibc reads at start), nor where the C library is not glibc.
    """
    import ctypes
    import ctypes.util

    if environ.get("MALLOC_MMAP_THRESHOLD_") or environ.get("MALLOC_TRIM_THRESHOLD_"):
        return False
    name = ctypes.util.find_library("c")
    if not name:
        return False
    try:
        mallopt = ctypes.CDLL(name).mallopt
    except (OSError, AttributeError):  # not glibc: nothing to tune
        return False
    mmap_pinned = mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)
    trim_pinned = mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD)
    return bool(mmap_pinned and trim_pinned)
