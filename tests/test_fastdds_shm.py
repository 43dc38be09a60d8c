"""Fast DDS shared-memory files of dead participants are found and removed; a living one's never are."""
from __future__ import annotations

import fcntl
import os
import time

from vs_runtime.fastdds_shm import remove_zombies, zombies


def _files(shm, name: str, age_s: float, mutex: bool = False) -> list:
    paths = [shm / name, shm / f"{name}_el"] + ([shm / f"sem.{name}_mutex"] if mutex else [])
    for p in paths:
        p.write_bytes(b"x" * 100)
        os.utime(p, (time.time() - age_s,) * 2)
    return paths


def test_only_the_files_of_dead_owners_that_are_not_brand_new_go(tmp_path):
    dead = _files(tmp_path, "fastrtps_0123456789abcdef", 60.0)
    dead_port = _files(tmp_path, "fastrtps_port7411", 60.0, mutex=True)
    young = _files(tmp_path, "fastrtps_fedcba9876543210", 1.0)  # its owner may be locking it right now
    living = _files(tmp_path, "fastrtps_port7413", 60.0)
    other = tmp_path / "not_fastdds_el"
    other.write_text("x")
    os.utime(other, (time.time() - 60,) * 2)
    held = os.open(living[1], os.O_RDWR)
    fcntl.flock(held, fcntl.LOCK_SH)  # as a living participant holds its port's lock
    try:
        assert sorted(zombies(tmp_path)) == sorted(dead + dead_port)
        assert remove_zombies(tmp_path) == (5, 500)
    finally:
        os.close(held)
    assert not any(p.exists() for p in dead + dead_port)
    assert all(p.exists() for p in young + living) and other.exists()
    assert zombies(tmp_path) == [tmp_path / "fastrtps_port7413", living[1]]  # its owner gone now
