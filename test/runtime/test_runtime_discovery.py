"""``scripts/measure_discovery.py``: how long a process joining a running graph takes to discover it (the figure in
the Fast DDS profile's comment and README comes from it), and the profile setting it measures."""
from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from avplug_msgs_py import FASTDDS_PROFILES_FILE

SCRIPT = Path(__file__).resolve().parents[2] / 'scripts' / 'measure_discovery.py'


def test_profile_announces_more_often_than_fast_dds_default_and_keeps_the_lease():
    ns = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    config = ET.parse(FASTDDS_PROFILES_FILE).getroot().find(
        'p:participant[@is_default_profile="true"]/p:rtps/p:builtin/p:discovery_config', ns)
    period = config.find('p:leaseAnnouncement', ns)
    period_s = int(period.find('p:sec', ns).text) + int(period.find('p:nanosec', ns).text) * 1e-9
    assert 0.0 < period_s < 3.0  # Fast DDS's default is 3 s
    assert config.find('p:leaseDuration', ns) is None  # the default 20 s lease: far above the announcements


@pytest.mark.integration
@pytest.mark.parametrize('profile', ['project', 'mixed'])  # mixed: a stock joiner (rviz2, a user's node)
def test_measure_discovery_reports_every_join(profile):
    proc = subprocess.run([sys.executable, str(SCRIPT), '--joins', '2', '--profile', profile], capture_output=True,
                          text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    summary = (result['profile'], result['range'], result['joins'], result['not_found'])
    assert summary == (profile, 'localhost', 2, 0), result
    assert len(result['join_s']) == 2 and all(0.0 < s < 30.0 for s in result['join_s']), result
    assert result['max_s'] == max(result['join_s']) and min(result['join_s']) <= result['median_s'] <= result['max_s']


def test_measure_discovery_rejects_no_joins_with_one_line():
    proc = subprocess.run([sys.executable, str(SCRIPT), '--joins', '0'], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip() == 'measure_discovery: --joins must be >= 1'
