"""``scripts/measure_stock_delivery.py``: the delivery ratio README quotes for stock subscribers (issue 13, item 4).

The figure itself is a 60 s run under load; here a short run checks that the script measures every stream it claims
and refuses bad arguments.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / 'scripts' / 'measure_stock_delivery.py'
STREAMS = {f'/wrist_camera/{topic} {reliability}'
           for topic in ('color/image_raw', 'depth/image_raw', 'points') for reliability in ('best_effort', 'reliable')}


@pytest.mark.integration
def test_measure_stock_delivery_reports_each_stream_to_a_stock_subscriber():
    proc = subprocess.run([sys.executable, str(SCRIPT), '--duration-s', '2', '--rate-hz', '5', '--load-procs', '0'],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert (result['publisher_profile'], result['published_frames']) == ('project', 10), result  # 2 s at 5 Hz
    assert set(result['received_fraction']) == STREAMS, result
    assert all(0.0 <= f <= 1.0 for f in result['received_fraction'].values()), result


@pytest.mark.parametrize('bad', [['--duration-s', '0'], ['--rate-hz', '-1'], ['--load-procs', '-1']])
def test_measure_stock_delivery_rejects_a_bad_argument_with_one_line(bad):
    proc = subprocess.run([sys.executable, str(SCRIPT), *bad], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip() == 'measure_stock_delivery: --duration-s and --rate-hz must be > 0, --load-procs >= 0'
