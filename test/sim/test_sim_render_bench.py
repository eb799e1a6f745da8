"""`avplug-bench render`: last stdout line is the documented JSON object; bad arguments exit non-zero."""
import json
import subprocess
import sys
from pathlib import Path

BENCH = str(Path(sys.prefix) / 'bin' / 'avplug-bench')


def test_sim_render_bench_prints_json_last_line():
    out = subprocess.run([BENCH, 'render', '--frames', '3', '--warmup', '1', '--tier', '1'], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    last = json.loads(out.stdout.strip().splitlines()[-1])
    assert last['width'] == 640 and last['height'] == 480 and last['frames'] == 3
    assert last['frame_ms_median'] > 0 and 0 < last['valid_fraction_mean'] <= 1


def test_sim_render_bench_rejects_bad_arguments():
    for argv in (['--frames', '0'], ['--tier', '7'], ['--scene', 'moon']):
        out = subprocess.run([BENCH, 'render', *argv], capture_output=True, text=True, timeout=120)
        assert out.returncode != 0 and out.stderr.strip()
