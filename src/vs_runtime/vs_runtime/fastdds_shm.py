"""Fast DDS shared-memory files left behind by processes that died: found and removed, as `fastdds shm clean` does.

Each Fast DDS participant maps a segment (``/dev/shm/fastrtps_<id>``, 16 MiB with config/fastdds.xml)
and listening ports (``fastrtps_port<N>``), each with an ``_el`` file that its living owner holds
locked (flock). A process killed with SIGKILL, or crashed, never removes them: the memory stays taken
until the machine restarts. A test suite that kills nodes on purpose left 1613 of them, 12.5 GB of a
24 GB machine's memory, over a few runs. The ``fastdds`` tool that cleans them is not among the PyPI
wheels, so this does the same: a file set whose ``_el`` lock nobody holds, and which is not brand new
(a participant being made creates its files, then locks them), is removed.
"""
from __future__ import annotations

import fcntl
import os
import time
from pathlib import Path

SHM_DIR = Path("/dev/shm")
PREFIX = "fastrtps_"
LOCK_SUFFIX = "_el"
MIN_AGE_S = 10.0  # younger files may belong to a participant still being made


def _unowned(lock_file: Path) -> bool:
    """Whether nobody holds ``lock_file``'s flock (its owner is dead)."""
    try:
        fd = os.open(lock_file, os.O_RDWR)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return True
    finally:
        os.close(fd)


def zombies(shm_dir: Path = SHM_DIR, min_age_s: float = MIN_AGE_S) -> list[Path]:
    """Every file of a dead participant's segment or port: the segment or port, its ``_el``, its mutex."""
    now = time.time()
    found: list[Path] = []
    for lock_file in shm_dir.glob(f"{PREFIX}*{LOCK_SUFFIX}"):
        try:
            if now - lock_file.stat().st_mtime < min_age_s:
                continue
        except OSError:
            continue  # removed meanwhile
        if not _unowned(lock_file):
            continue
        name = lock_file.name[:-len(LOCK_SUFFIX)]
        found += [p for p in (shm_dir / name, lock_file, shm_dir / f"sem.{name}_mutex") if p.exists()]
    return found


def remove_zombies(shm_dir: Path = SHM_DIR, min_age_s: float = MIN_AGE_S) -> tuple[int, int]:
    """Remove :func:`zombies`; (files removed, bytes freed)."""
    count = freed = 0
    for path in zombies(shm_dir, min_age_s):
        try:
            size = path.stat().st_size
            path.unlink()
        except OSError:
            continue
        count, freed = count + 1, freed + size
    return count, freed
