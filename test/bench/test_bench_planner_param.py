"""`avplug-bench rollouts --planner-param KEY=VALUE`: parsing, validation (exit 2, one line), and the record."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from sim_bridge.bench.rollouts import parse_planner_params

BENCH = [sys.executable, '-m', 'sim_bridge.bench.cli']


def test_bench_planner_param_parses_typed_values():
    got = parse_planner_params(['occlusion_aware_gain=false', 'alpha=0.5', 'num_cone_rays=32',
                                'target_views=TRUE', 'min_revisit_angle_deg = 0'])
    assert got == {'occlusion_aware_gain': False, 'alpha': 0.5, 'num_cone_rays': 32, 'target_views': True,
                   'min_revisit_angle_deg': 0.0}
    assert type(got['num_cone_rays']) is int and type(got['alpha']) is float
    assert parse_planner_params([]) == {}


@pytest.mark.parametrize('spec, words', [
    ('no_such_key=1', 'unknown AvplugParams key'),
    ('alpha', 'KEY=VALUE'),
    ('occlusion_aware_gain=maybe', 'boolean'),
    ('num_cone_rays=1.5', 'int'),
    ('alpha=2', 'alpha: must be in [0, 1]'),
])
def test_bench_planner_param_rejects_bad_specs(spec, words):
    with pytest.raises(ValueError, match=words.replace('[', r'\[').replace(']', r'\]')):
        parse_planner_params([spec])


def test_bench_planner_param_bad_key_exits_2_with_one_line(tmp_path):
    proc = subprocess.run([*BENCH, 'rollouts', '--scene', 'tabletop', '--tier', '1', '--policy', 'avplug',
                           '--rollouts', '1', '--planner-param', 'bogus=1', '--out', str(tmp_path / 'o')],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and 'bogus' in lines[0]
    assert not (tmp_path / 'o' / 'results.json').exists()


def test_bench_planner_param_reaches_the_planner_and_the_summary(tmp_path):
    out = tmp_path / 'o'
    proc = subprocess.run([*BENCH, 'rollouts', '--scene', 'tabletop', '--tier', '1', '--policy', 'avplug',
                           '--rollouts', '1', '--seed', '3', '--max-steps', '2', '--jobs', '0', '--no-execute',
                           '--probe-scenes', '0',
                           '--planner-param', 'occlusion_aware_gain=false', '--episode-param',
                           'resolution_partial_m=0.05', '--episode-param', 'resolution_full_m=0.05',
                           '--out', str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads((out / 'results.json').read_text())
    assert data['summary']['planner_params'] == {'occlusion_aware_gain': False}
    assert data['summary']['episode_params'] == {'resolution_partial_m': 0.05, 'resolution_full_m': 0.05}
    # the episode's resolution rule decided the map: the override arrived in ExecutiveParams
    assert data['rollouts'][0]['resolution_m'] == 0.05
    table = (out / 'table.md').read_text()
    assert 'occlusion_aware_gain=False' in table and 'resolution_full_m=0.05' in table
