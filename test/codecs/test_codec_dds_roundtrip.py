"""Real DDS round trip: ``avplug-cloud-talker`` and ``avplug-cloud-listener`` as two processes exchange a 640x480
PointCloud2; the listener's digest of the decoded array must equal the hash of the cloud reconstructed here.
Plus the probe tools' failure paths (timeouts, bad arguments) and the decode benchmark's output format."""
from __future__ import annotations

import hashlib
import json
import subprocess

import numpy as np
import pytest

from avplug_msgs_py import names
from avplug_msgs_py.point_cloud2 import xyz_to_cloud
from avplug_msgs_py.qos import SENSOR_DATA_QOS
from avplug_nodes.tools.cloud_probe import PROBE_STAMP_NS, make_probe_points
from ros_helpers import console_script

PROC_TIMEOUT_S = 120.0  # a 640x480 exchange takes ~2 s here; generous for a loaded 2-core machine


def _expected_sha256(seed: int) -> tuple[str, int]:
    pts = make_probe_points(seed=seed)
    assert pts.shape == (480, 640, 3) and pts.dtype == np.float32
    nan_points = int(np.isnan(pts).any(axis=2).sum())
    assert 0 < nan_points < pts.shape[0] * pts.shape[1]  # the probe really carries NaNs
    return hashlib.sha256(np.ascontiguousarray(pts, dtype='<f4').tobytes()).hexdigest(), nan_points


@pytest.mark.integration
@pytest.mark.parametrize('layout,qos,point_step', [('packed', 'sensor', 12), ('padded', 'reliable', 24)])
def test_codec_dds_cloud_talker_listener_bit_exact(node_processes, tmp_path, layout, qos, point_step):
    topic = f'{names.PROBE_CLOUD_TOPIC}_{layout}'
    ack_topic = f'{names.PROBE_ACK_TOPIC}_{layout}'
    out = tmp_path / 'digest.json'
    seed = 7
    listener = node_processes.start('avplug-cloud-listener', args=[
        '--topic', topic, '--ack-topic', ack_topic, '--output', str(out), '--qos', qos, '--timeout-s', '90'])
    talker = node_processes.start('avplug-cloud-talker', args=[
        '--topic', topic, '--ack-topic', ack_topic, '--seed', str(seed), '--layout', layout, '--qos', qos,
        '--timeout-s', '90'])
    assert listener.proc.wait(timeout=PROC_TIMEOUT_S) == 0
    assert talker.proc.wait(timeout=PROC_TIMEOUT_S) == 0
    assert 'digest matches' in talker.log_text()

    result = json.loads(out.read_text())
    sha256, nan_points = _expected_sha256(seed)
    assert result['sha256'] == sha256
    assert result['shape'] == [480, 640, 3] and result['dtype'] == 'float32'
    assert result['nan_points'] == nan_points and result['is_dense'] is False
    assert result['point_step'] == point_step
    assert result['frame_id'] == names.CAMERA_OPTICAL_FRAME and result['stamp_ns'] == PROBE_STAMP_NS


@pytest.mark.integration
def test_codec_dds_listener_drops_malformed_and_keeps_running(node_processes, ros_node, tmp_path):
    """A malformed cloud gives one warning naming the field; the next good one is decoded."""
    from sensor_msgs.msg import PointCloud2

    topic = f'{names.PROBE_CLOUD_TOPIC}_malformed'
    out = tmp_path / 'digest.json'
    listener = node_processes.start('avplug-cloud-listener', args=[
        '--topic', topic, '--ack-topic', f'{names.PROBE_ACK_TOPIC}_malformed', '--output', str(out),
        '--timeout-s', '90', '--linger-s', '1'])
    pts = make_probe_points(seed=3, height=24, width=32)
    bad = xyz_to_cloud(pts, names.CAMERA_OPTICAL_FRAME, 1)
    bad.is_bigendian = True
    good = xyz_to_cloud(pts, names.CAMERA_OPTICAL_FRAME, 2)
    pub = ros_node.node.create_publisher(PointCloud2, topic, SENSOR_DATA_QOS)

    def publish_until(msg, done) -> bool:
        # best effort: republish until the listener shows it got one (bounded by spin_until's timeout)
        def step():
            pub.publish(msg)
            ros_node.spin_for(0.1)
            return done()
        return ros_node.spin_until(step, timeout_s=60.0)

    assert publish_until(bad, lambda: 'dropped PointCloud2: PointCloud2.is_bigendian' in listener.log_text())
    assert listener.alive()
    assert publish_until(good, lambda: not listener.alive())
    assert listener.proc.wait(timeout=PROC_TIMEOUT_S) == 0
    warnings = [line for line in listener.log_text().splitlines() if 'dropped PointCloud2' in line]
    assert warnings and all('is_bigendian: expected False' in line for line in warnings)
    result = json.loads(out.read_text())
    assert result['sha256'] == hashlib.sha256(np.ascontiguousarray(pts, '<f4').tobytes()).hexdigest()


def _run(executable: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([console_script(executable), *args], capture_output=True, text=True,
                          timeout=PROC_TIMEOUT_S)


@pytest.mark.integration
def test_codec_dds_listener_times_out_with_one_line():
    res = _run('avplug-cloud-listener', '--topic', '/avplug_test/nobody_publishes', '--timeout-s', '1')
    assert res.returncode == 1
    reason = [line for line in res.stderr.splitlines() if 'error:' in line]
    assert reason == ['avplug-cloud-listener: error: no valid PointCloud2 on /avplug_test/nobody_publishes '
                      'within 1 s']


@pytest.mark.integration
def test_codec_dds_talker_times_out_with_one_line():
    res = _run('avplug-cloud-talker', '--topic', '/avplug_test/nobody_listens', '--ack-topic',
               '/avplug_test/nobody_acks', '--timeout-s', '1', '--height', '4', '--width', '4')
    assert res.returncode == 1
    reason = [line for line in res.stderr.splitlines() if 'error:' in line]
    assert len(reason) == 1 and reason[0].startswith('avplug-cloud-talker: error: no ack on /avplug_test/nobody_acks')


@pytest.mark.parametrize('executable,args,fragment', [
    ('avplug-cloud-talker', ['--period-s', '-1'], "argument --period-s: must be > 0, got -1"),
    ('avplug-cloud-talker', ['--layout', 'weird'], "argument --layout: invalid choice: 'weird'"),
    ('avplug-cloud-listener', ['--timeout-s', 'soon'], 'argument --timeout-s'),
    ('avplug-cloud-listener', ['--bogus'], 'unrecognized arguments: --bogus'),
])
def test_codec_probe_bad_arguments_one_line(executable, args, fragment):
    res = _run(executable, *args)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f'{executable}: error: ') and fragment in lines[0]


def test_codec_decode_bench_output(capsys):
    from sim_bridge.bench.cli import main as bench_main

    assert bench_main(['decode', '--repeats', '3', '--warmup', '0', '--width', '32', '--height', '24']) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    result = json.loads(last)
    assert (result['width'], result['height']) == (32, 24)
    assert result['pointcloud2_decode_ms_median'] > 0 and result['image_32fc1_decode_ms_median'] > 0
    assert result['padded_point_step'] == 24


def test_codec_decode_bench_bad_arguments(capsys):
    from sim_bridge.bench.cli import main as bench_main

    assert bench_main(['decode', '--repeats', '0']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ['avplug-bench decode: error: --repeats must be > 0, got 0']
