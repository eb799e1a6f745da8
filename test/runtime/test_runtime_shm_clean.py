"""Zombie Fast DDS shared-memory files (``avplug_msgs_py.shm_clean``): a killed node leaves its segment in /dev/shm;
the cleaner removes what no live process holds, and nothing else."""
from __future__ import annotations

import fcntl
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from avplug_msgs_py.shm_clean import CleanResult, clean_zombies, main

from ros_helpers import console_script, default_signals

SEGMENT = 'fastrtps_0123456789abcdef'


def _touch(path: Path, age_s: float, size: int = 0) -> Path:
    path.write_bytes(b'\0' * size)
    t = time.time() - age_s
    os.utime(path, (t, t))
    return path


def test_shm_clean_removes_zombies_and_leaves_live_young_and_foreign_files(tmp_path):
    # a zombie segment (old, lock free), a live one (a lock held), a young one (being created), a zombie port with
    # both lock files and its semaphore, and files that are not Fast DDS's
    _touch(tmp_path / SEGMENT, 60, 8192)
    _touch(tmp_path / f'{SEGMENT}_el', 60)
    live = 'fastrtps_fedcba9876543210'
    _touch(tmp_path / live, 60, 4096)
    _touch(tmp_path / f'{live}_el', 60)
    young = 'fastrtps_00000000000000aa'
    _touch(tmp_path / young, 0)
    _touch(tmp_path / f'{young}_el', 0)
    for suffix in ('', '_el', '_sl'):
        _touch(tmp_path / f'fastrtps_port7411{suffix}', 60)
    _touch(tmp_path / 'sem.fastrtps_port7411_mutex', 60)
    _touch(tmp_path / 'other_file', 60)
    _touch(tmp_path / 'fastrtps_port7413', 60)  # a port segment without lock files: not ours to judge
    fd = os.open(tmp_path / f'{live}_el', os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        r = clean_zombies(tmp_path, min_age_s=10.0)
    finally:
        os.close(fd)
    assert (r.segments_removed, r.ports_removed, r.in_use) == (1, 1, 1)
    assert r.bytes_freed >= 8192
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted([live, f'{live}_el', young, f'{young}_el', 'other_file', 'fastrtps_port7413'])
    # the live one's owner has gone: now it is a zombie too
    assert clean_zombies(tmp_path, min_age_s=10.0).segments_removed == 1
    assert clean_zombies(tmp_path / 'missing') == CleanResult(0, 0, 0, 0)  # no such directory: nothing to do


def test_shm_clean_cli_prints_one_line_and_rejects_a_negative_age(capsys):
    assert main(['--min-age-s', '3600']) == 0  # only files older than an hour: leaves this session's alone
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and out[0].startswith('shm_clean: removed ')
    with pytest.raises(SystemExit) as exc:
        main(['--min-age-s', '-1'])
    assert exc.value.code == 2


def _mapped_segments(pid: int) -> set[str]:
    try:
        text = Path(f'/proc/{pid}/maps').read_text()
    except OSError:
        return set()
    return set(re.findall(r'/dev/shm/(fastrtps_[0-9a-z]{16})\b', text))


def _own_segments(pid: int) -> set[str]:
    """The segments ``pid`` owns: of those it maps (a participant also maps the segments of the participants it
    hears from, to read them), the ones whose lock file it holds (/proc/locks: flock holder pid and inode)."""
    held = set()
    for line in Path('/proc/locks').read_text().splitlines():
        fields = line.split()
        if len(fields) > 5 and fields[1] == 'FLOCK' and fields[4] == str(pid):
            held.add(int(fields[5].rsplit(':', 1)[1]))
    own = set()
    for seg in _mapped_segments(pid):
        try:
            if (Path('/dev/shm') / f'{seg}_el').stat().st_ino in held:
                own.add(seg)
        except OSError:
            pass
    return own


@pytest.mark.integration
def test_shm_clean_removes_a_killed_nodes_segment_and_keeps_a_live_ones(tmp_path):
    """A node killed with SIGKILL leaves its segment (the leak); the cleaner removes it, not a live node's."""
    procs = [subprocess.Popen([console_script('target_detector')], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True, preexec_fn=default_signals)
             for _ in range(2)]
    victim, survivor = procs
    try:
        deadline = time.monotonic() + 60.0  # a node maps its segment within ~1 s of starting
        # each node's own segment: the survivor may also map the victim's (after hearing from it), which is the
        # victim's to lose
        while time.monotonic() < deadline and not (_own_segments(victim.pid) and _own_segments(survivor.pid)):
            time.sleep(0.1)
        killed, kept = _own_segments(victim.pid), _own_segments(survivor.pid)
        assert killed and kept, 'the nodes did not map a Fast DDS segment (profile without shared memory?)'
        os.killpg(victim.pid, signal.SIGKILL)
        victim.wait(timeout=10)
        assert all((Path('/dev/shm') / s).exists() for s in killed)  # what SIGKILL leaves behind
        time.sleep(1.5)  # older than the age guard (a participant being created elsewhere is left alone)
        clean_zombies(min_age_s=1.0)
        assert not any((Path('/dev/shm') / s).exists() for s in killed)
        assert all((Path('/dev/shm') / s).exists() for s in kept)
        assert survivor.poll() is None
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait(timeout=10)
