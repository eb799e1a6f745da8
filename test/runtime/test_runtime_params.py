"""Parameters from the cores' frozen dataclasses: ranges and messages (core.params), ROS descriptors and one-line
errors (node_runner.declare_params), and every executable's bad parameter -> one line, exit code 2."""
from __future__ import annotations

import dataclasses
import subprocess

import pytest
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter

from avplug_nodes.core.episode import ExecutiveParams
from avplug_nodes.core.occupancy_map import MapParams
from avplug_nodes.core.params import ParamError, check_fields, param, range_text
from avplug_nodes.core.suction_grasp import SuctionGraspParams
from avplug_nodes.core.target_detection import HsvParams
from avplug_nodes.core.view_planner import AvplugParams
from avplug_nodes.node_runner import ParameterError, declare_params
from ros_helpers import console_script

CORE_PARAMS = (ExecutiveParams, MapParams, AvplugParams, SuctionGraspParams, HsvParams)


@dataclasses.dataclass(frozen=True)
class _Knobs:
    gain: float = param(0.5, 'a gain', low=0.0, high=1.0)
    count: int = param(3, 'a count', low=1)
    mode: str = param('a', 'a mode', choices=('a', 'b'))
    standoff_m: float = param(None, 'optional', low=0.0, none_value=-1.0)
    pairs: tuple = param(((0, 10), (170, 180)), 'pairs', pairs=True)
    dyn_m: float = param(0.01, 'changes at run time', low=0.0, low_open=True, dynamic=True)

    def __post_init__(self):
        check_fields(self)


def test_runtime_every_core_dataclass_is_frozen_described_and_valid_by_default():
    for cls in CORE_PARAMS:
        inst = cls()
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(inst, dataclasses.fields(cls)[0].name, None)
        for f in dataclasses.fields(cls):
            assert f.metadata.get('description'), f'{cls.__name__}.{f.name} has no description'


@pytest.mark.parametrize('cls, bad, words', [
    (AvplugParams, {'alpha': 1.5}, 'alpha: must be in [0, 1], got 1.5'),
    (MapParams, {'resolution_m': 0.0}, 'resolution_m: must be in (0, 0.5], got 0.0'),
    (MapParams, {'backend': 'voxblox'}, "backend: expected one of dense, octomap, got 'voxblox'"),
    (ExecutiveParams, {'max_steps': -1}, 'max_steps: must be >= 0'),
    (SuctionGraspParams, {'ring_points': 2}, 'ring_points: must be >= 3'),
    (HsvParams, {'hue_ranges': ((10, 5),)}, 'hue_ranges: (10, 5) must satisfy'),
    (MapParams, {'clamp_min': 0.9, 'clamp_max': 0.5}, 'clamp_max: must exceed clamp_min'),
])
def test_runtime_a_bad_value_names_its_field(cls, bad, words):
    with pytest.raises(ParamError) as err:
        cls(**bad)
    assert words in str(err.value)


def test_runtime_range_text():
    assert range_text({'low': 0.0, 'high': 1.0}) == 'in [0, 1]'
    assert range_text({'low': 0.0, 'low_open': True}) == '> 0'
    assert range_text({'choices': ('a', 'b')}) == 'one of a, b'


@pytest.fixture
def node(ros_node):
    return ros_node.node


def _fresh_node(ros_node, name, overrides):
    import rclpy

    return rclpy.create_node(name, context=ros_node.context, parameter_overrides=overrides)


def test_runtime_declare_params_gives_descriptors_and_reads_overrides(ros_node):
    n = _fresh_node(ros_node, 'knobs', [Parameter('gain', Parameter.Type.INTEGER, 1),  # an int for a double: ok
                                        Parameter('standoff_m', Parameter.Type.DOUBLE, 0.2),
                                        Parameter('pairs', Parameter.Type.INTEGER_ARRAY, [0, 5, 175, 180])])
    try:
        k = declare_params(n, _Knobs)
        assert k == _Knobs(gain=1.0, standoff_m=0.2, pairs=((0, 5), (175, 180)))
        d = n.describe_parameter('gain')
        assert d.type == ParameterType.PARAMETER_DOUBLE and d.read_only and 'a gain' in d.description
        assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) == (0.0, 1.0)
        assert n.describe_parameter('count').integer_range[0].from_value == 1
        assert not n.describe_parameter('dyn_m').read_only  # the node applies it at run time
        assert n.get_parameter('standoff_m').value == 0.2
        # read-only parameters refuse a runtime change
        assert not n.set_parameters([Parameter('count', Parameter.Type.INTEGER, 5)])[0].successful
    finally:
        n.destroy_node()


def test_runtime_declare_params_fields_declares_only_those_and_keeps_the_other_defaults(ros_node):
    n = _fresh_node(ros_node, 'some_knobs', [Parameter('gain', Parameter.Type.DOUBLE, 0.25),
                                             Parameter('count', Parameter.Type.INTEGER, 7)])  # count: not declared
    try:
        k = declare_params(n, _Knobs, fields=('gain', 'mode'))
        assert k == _Knobs(gain=0.25)  # the override of an undeclared field does not reach it
        assert n.has_parameter('gain') and n.has_parameter('mode') and not n.has_parameter('count')
        with pytest.raises(ValueError, match='has no field nope'):
            declare_params(n, _Knobs, fields=('nope',))
    finally:
        n.destroy_node()


@pytest.mark.parametrize('override, words', [
    (Parameter('gain', Parameter.Type.DOUBLE, 2.0), 'parameter gain: must be in [0, 1]'),
    (Parameter('mode', Parameter.Type.STRING, 'z'), "parameter mode: expected one of a, b, got 'z'"),
    (Parameter('count', Parameter.Type.STRING, 'three'), 'parameter count: wrong type'),
    (Parameter('pairs', Parameter.Type.INTEGER_ARRAY, [1, 2, 3]), 'parameter pairs: needs pairs'),
])
def test_runtime_declare_params_bad_override_is_one_parameter_error(ros_node, override, words):
    n = _fresh_node(ros_node, 'bad_knobs', [override])
    try:
        with pytest.raises(ParameterError) as err:
            declare_params(n, _Knobs)
        assert words in str(err.value) and '\n' not in str(err.value)
    finally:
        n.destroy_node()


@pytest.mark.parametrize('exe, arg, words', [
    ('octree_mapper', 'resolution_m:=-0.01', 'parameter resolution_m: must be in (0, 0.5]'),
    ('target_detector', 'sat_min:=300', 'parameter sat_min: must be in [0, 255]'),
    ('suction_grasp_planner', 'ring_points:=2', 'parameter ring_points: must be >= 3'),
    ('view_planner', 'alpha:=1.5', 'parameter alpha: must be in [0, 1]'),
    ('arm_executive', 'observe_timeout_s:=-1.0', 'parameter observe_timeout_s: must be > 0'),
    ('sim_bridge', 'tier:=7', 'parameter tier: must be in [1, 3]'),
])
def test_runtime_every_node_exits_2_with_one_line_on_a_bad_parameter(exe, arg, words):
    proc = subprocess.run([console_script(exe), '--ros-args', '-p', arg], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = [ln for ln in (proc.stdout + proc.stderr).splitlines() if ln.strip()
             and not ln.startswith('pybullet build time')]
    assert len(lines) == 1 and lines[0].startswith(f'{exe}: ') and words in lines[0], lines


def test_runtime_an_unparsable_ros_argument_exits_2():
    """rcl refuses '-p host:=' in rclpy.init: exit 2 with the reason (an init that failed is not a shutdown)."""
    proc = subprocess.run([console_script('target_detector'), '--ros-args', '-p', 'host:='], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert 'target_detector: bad --ros-args' in proc.stderr
