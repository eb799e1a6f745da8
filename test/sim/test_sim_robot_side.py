"""sim_bridge.robot_side: the simulator judges a frame as the robot-side graph's first grasp plan does (ROS-free).

The start-view sampler of the benchmark and of the sim_bridge node, and the difficulty probe, all use
``first_frame_judge``; the planner settings come from ``robot_grasp_params``."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from avplug_msgs_py.sensor_spec import CARMINE_NEAR_M, NOISY_SENSOR_GRASP_PARAMS
from avplug_nodes.core.episode import ExecutiveParams
from avplug_nodes.core.occupancy_map import MapParams
from avplug_nodes.core.types import GraspPlanResult, RGBDFrame
from sim_bridge.camera import DEFAULT_INTRINSICS
from sim_bridge.robot_side import first_frame_judge, robot_grasp_params, target_detector
from sim_bridge.sensing import SensingParams

H, W = DEFAULT_INTRINSICS.height, DEFAULT_INTRINSICS.width


def _frame(target_px: int) -> RGBDFrame:
    """A camera 0.5 m above a flat floor, looking down; ``target_px`` pixels of the ground-truth mask are target."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # optical +z = world -z
    T[2, 3] = 0.5
    mask = np.zeros((H, W), dtype=bool)
    mask.flat[:target_px] = True
    return RGBDFrame(rgb=np.zeros((H, W, 3), np.uint8), depth_m=np.full((H, W), 0.5, np.float32),
                     intrinsics=DEFAULT_INTRINSICS, T_world_camera=T, target_mask_gt=mask)


class _Oracle:
    """Records what the judge gives the planner; answers 'ok' when told to."""

    def __init__(self, uses_map: bool, answer: str = 'no_grasp'):
        self.uses_map, self.answer, self.calls = uses_map, answer, []

    def plan(self, frame, mask=None, occupancy=None):
        self.calls.append((mask, occupancy))
        return GraspPlanResult(self.answer, None, {}, 0, 0.75)


def test_robot_grasp_params_know_the_workcell_and_the_realistic_sensors_settings():
    ideal = robot_grasp_params('counter', 'ideal')
    assert ideal.workcell == 'counter' and ideal.sensor_near_m == 0.0 and ideal.depth_smoothing_px == 0
    real = robot_grasp_params('tabletop', 'realistic')
    assert real.workcell == 'tabletop' and real.sensor_near_m == CARMINE_NEAR_M == SensingParams().near_m
    assert {k: getattr(real, k) for k in NOISY_SENSOR_GRASP_PARAMS} == NOISY_SENSOR_GRASP_PARAMS
    assert robot_grasp_params('tabletop', 'realistic', {'sensor_near_m': 0.2}).sensor_near_m == 0.2  # overrides last
    with pytest.raises(ValueError, match='sensing must be one of'):
        robot_grasp_params('tabletop', 'noisy')


def test_first_frame_judge_gives_the_planner_the_detectors_mask_and_the_frames_map_at_the_episode_resolution():
    oracle = _Oracle(uses_map=True, answer='ok')
    episode = ExecutiveParams()
    judge = first_frame_judge(oracle, target_detector('ground_truth'), MapParams(), episode)
    frame = _frame(target_px=500)
    assert judge(frame) is True
    mask, occupancy = oracle.calls[-1]
    np.testing.assert_array_equal(mask, frame.target_mask_gt)
    # the target is in view: the seed's rule gives the coarse map, and the frame's floor is in it
    assert occupancy is not None and occupancy.resolution_m == pytest.approx(episode.resolution_partial_m)
    assert occupancy.counts()['occupied'] > 0

    # a fixed rule keeps the map's own resolution
    fixed = dataclasses.replace(episode, resolution_rule='fixed')
    first_frame_judge(oracle, target_detector('ground_truth'), MapParams(resolution_m=0.02), fixed)(frame)
    assert oracle.calls[-1][1].resolution_m == pytest.approx(0.02)


def test_first_frame_judge_builds_no_map_without_the_target_or_for_an_oracle_without_map_checks():
    with_map = _Oracle(uses_map=True)
    assert first_frame_judge(with_map, target_detector('ground_truth'), MapParams(), ExecutiveParams())(
        _frame(target_px=0)) is False
    assert with_map.calls[-1][1] is None
    no_map = _Oracle(uses_map=False)
    first_frame_judge(no_map, target_detector('ground_truth'), MapParams(), ExecutiveParams())(_frame(500))
    assert no_map.calls[-1][1] is None


def test_target_detector_names_the_choices_and_needs_a_ground_truth_mask():
    with pytest.raises(ValueError, match='detector must be one of'):
        target_detector('oracle')
    frame = dataclasses.replace(_frame(10), target_mask_gt=None)
    with pytest.raises(RuntimeError, match='no target_mask_gt'):
        target_detector('ground_truth')(frame)
    assert not target_detector('hsv')(_frame(10)).any()  # a black image has no red target
