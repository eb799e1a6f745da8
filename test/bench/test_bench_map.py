"""`avplug-bench map` (`sim_bridge/bench/map_bench.py`): its last stdout line is the documented JSON object, the dense
and OctoMap backends build the same map from the same frames, and `--no-octomap` leaves the OctoMap fields empty."""
import json
import subprocess
import sys
from pathlib import Path

BENCH = str(Path(sys.prefix) / 'bin' / 'avplug-bench')
SMALL = ['map', '--scenes', '1', '--frames', '2', '--rays', '1000', '--repeats', '2', '--tier', '1']


def _run(*extra: str) -> dict:
    out = subprocess.run([BENCH, *SMALL, *extra], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_map_bench_json_and_backend_agreement():
    last = _run()
    assert (last['frames'], last['resolution_m'], last['scene'], last['tier']) == (2, 0.01, 'tabletop', 1)
    assert last['points_per_frame_median'] > 10_000  # a 640x480 frame of a scene, NaN returns dropped
    assert 0 < last['insert_ms_q1'] <= last['insert_ms_median'] <= last['insert_ms_q3']
    assert 0 < last['raycast_ms_q1'] <= last['raycast_100k_ms_median'] <= last['raycast_ms_q3']
    assert last['octomap_insert_ms_median'] > 0
    # the same frames in the same order: both backends label every workspace voxel alike
    assert last['backend_agreement_min'] >= 0.999
    # the default workspace holds more voxels than the bare worksurface, and its memory grows with them
    assert last['voxel_count'] > last['worksurface_voxel_count'] > 0
    per_voxel = last['memory_bytes'] / last['voxel_count']
    assert per_voxel == last['worksurface_memory_bytes'] / last['worksurface_voxel_count']


def test_map_bench_without_octomap():
    last = _run('--no-octomap')
    assert last['octomap_insert_ms_median'] is None and last['backend_agreement_min'] is None
    assert last['octomap_memory_bytes_median'] is None
    assert last['insert_ms_median'] > 0 and last['frames'] == 2
