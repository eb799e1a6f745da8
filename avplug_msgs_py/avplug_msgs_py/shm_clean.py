"""Remove the shared-memory files that Fast DDS leaves behind when a process is killed (SIGKILL, a crash).

Fast DDS's shared-memory transport (the project's profile gives each participant a 128 MB segment, see
``avplug_msgs_py.FASTDDS_PROFILES_FILE``) keeps, in ``/dev/shm``, per participant a segment ``fastrtps_<16 hex>``
with a lock file ``fastrtps_<16 hex>_el``, and per listening port ``fastrtps_port<N>`` with ``_el`` / ``_sl`` lock
files and a ``sem.fastrtps_port<N>_mutex`` semaphore. A live owner holds an exclusive ``flock`` on the lock file for as
long as it runs; a clean exit removes all of them. A process that is killed cannot: its files stay, and the pages
it touched stay in memory (tmpfs) until someone deletes them. A test suite that kills nodes on purpose (the fault
tests, a launcher's SIGKILL after its grace) leaked 2-3 GB per run this way, enough to exhaust a 24 GB machine
after a few runs.

A file set is a zombie when its lock file can be locked now (no live owner) and is older than ``min_age_s`` (a
participant being created has made its files but may not hold the lock yet). This is the test Fast DDS's own
``fastdds shm clean`` applies; the age guard is ours. Linux only (``/dev/shm``); elsewhere nothing is done.

``python -m avplug_msgs_py.shm_clean`` removes the zombies and prints one line with what it removed.
"""
from __future__ import annotations

import argparse
import errno
import fcntl
import os
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

SHM_DIR = Path('/dev/shm')
MIN_AGE_S = 10.0
_SEGMENT_LOCK = re.compile(r'^fastrtps_[0-9a-z]{16}_(el|sl)$')
_PORT_LOCK = re.compile(r'^fastrtps_port\d{1,5}_(el|sl)$')


@dataclass(frozen=True)
class CleanResult:
    """Zombie file sets removed (segments, ports), those left because an owner holds them (in use), and the bytes
    of memory the removed files held (tmpfs blocks)."""

    segments_removed: int
    ports_removed: int
    in_use: int
    bytes_freed: int


def _is_locked(path: Path) -> bool:
    """Whether a live process holds a lock on ``path`` (we can lock it: no one does). A file that vanished in the
    meantime counts as locked: its owner removed it, there is nothing to clean."""
    try:
        fd = os.open(path, os.O_RDWR)
    except FileNotFoundError:
        return True
    except PermissionError:
        return True  # another user's participant: not ours to judge
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
            return True
        raise
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def _remove(path: Path) -> int:
    """Delete ``path`` if it exists; return the bytes of memory it held."""
    try:
        held = path.stat().st_blocks * 512
        path.unlink()
        return held
    except FileNotFoundError:
        return 0


def clean_zombies(shm_dir: Path = SHM_DIR, min_age_s: float = MIN_AGE_S) -> CleanResult:
    """Remove every zombie Fast DDS segment and port file set in ``shm_dir`` (module docstring)."""
    try:
        names = os.listdir(shm_dir)
    except (FileNotFoundError, NotADirectoryError):
        return CleanResult(0, 0, 0, 0)
    now = time.time()
    locks: dict[str, list[Path]] = {}  # file set (the segment's or port's name) -> its lock files
    for name in names:
        if _SEGMENT_LOCK.match(name) or _PORT_LOCK.match(name):
            locks.setdefault(name[:-3], []).append(shm_dir / name)
    segments = ports = in_use = freed = 0
    for base in sorted(locks):
        try:
            if any(now - lock.stat().st_mtime < min_age_s for lock in locks[base]):
                continue
        except FileNotFoundError:
            continue  # removed by its owner meanwhile
        if any(_is_locked(lock) for lock in locks[base]):
            in_use += 1
            continue
        freed += _remove(shm_dir / base) + sum(_remove(lock) for lock in locks[base])
        if base.startswith('fastrtps_port'):
            freed += _remove(shm_dir / f'sem.{base}_mutex')
            ports += 1
        else:
            segments += 1
    return CleanResult(segments, ports, in_use, freed)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog='python -m avplug_msgs_py.shm_clean', description=__doc__.splitlines()[0])
    parser.add_argument('--min-age-s', type=float, default=MIN_AGE_S,
                        help=f'leave files younger than this (default {MIN_AGE_S:g} s)')
    args = parser.parse_args(argv)
    if args.min_age_s < 0:
        parser.error('--min-age-s must be >= 0')
    r = clean_zombies(min_age_s=args.min_age_s)
    print(f'shm_clean: removed {r.segments_removed} zombie segments and {r.ports_removed} zombie ports '
          f'({r.bytes_freed / 1e6:.1f} MB); {r.in_use} in use')
    return 0


if __name__ == '__main__':
    sys.exit(main())
