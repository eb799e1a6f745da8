"""What the robot-side graph perceives and decides, for the simulator's own use: the target detector, the planarity
grasp planner's settings, and the start-view judge (ROS-free).

The seed's start view is rejection-sampled "until a non-graspable view is found" (§4). With the robot-side planner
deciding (``SimGraspOracle('planarity')``), "non-graspable" must be what the episode's first grasp plan will say
about that very frame: the same detector (the HSV mask can differ from the ground truth), the same planner settings
(the scene's workcell, the realistic sensor's near limit), and, for a map-aware planner, the map of that one frame
at the resolution the episode gives it. Otherwise an episode can start with a grasp in view, or the sampler can
reject views the episode would not have grasped from. The in-process benchmark (``sim_bridge.inprocess``) and the
``sim_bridge`` node (graph mode) both judge through ``first_frame_judge``.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Optional

import numpy as np

from avplug_msgs_py.camera_model import depth_to_world_points
from avplug_nodes.core.episode import ExecutiveParams, resolution_after_first_frame
from avplug_nodes.core.occupancy_map import MapParams, make_map
from avplug_nodes.core.suction_grasp import SuctionGraspParams
from avplug_nodes.core.types import RGBDFrame
from avplug_msgs_py.sensor_spec import NOISY_SENSOR_GRASP_PARAMS
from sim_bridge.sensing import SENSING_MODES

DETECTORS = ('ground_truth', 'hsv')


def target_detector(detector: str, detector_params: Optional[dict] = None) -> Callable[[RGBDFrame], np.ndarray]:
    """frame -> boolean target mask: the frame's ground-truth mask, or the HSV detector on its colour image (the
    target_detector node's core, ``HsvParams(**detector_params)``)."""
    if detector not in DETECTORS:
        raise ValueError(f'detector must be one of {DETECTORS}, got {detector!r}')
    if detector == 'hsv':
        from avplug_nodes.core.target_detection import HsvParams, HsvTargetDetector

        hsv = HsvTargetDetector(HsvParams(**(detector_params or {})))
        return lambda frame: np.asarray(hsv.detect(frame.rgb), dtype=bool)

    def ground_truth(frame: RGBDFrame) -> np.ndarray:
        if frame.target_mask_gt is None:
            raise RuntimeError('ground-truth detection asked for, but the frame carries no target_mask_gt')
        return np.asarray(frame.target_mask_gt, dtype=bool)
    return ground_truth


def robot_grasp_params(scene_kind: str, sensing: str, overrides: Optional[dict] = None) -> SuctionGraspParams:
    """The robot-side planner's settings in the simulator: it knows its workcell (``core.workcell``, as the graph's
    does: run_graph.sh sets ``workcell``), and with the realistic sensor it is configured for that sensor as one
    configures it for a real camera (``avplug_msgs_py.sensor_spec.NOISY_SENSOR_GRASP_PARAMS``: the near limit);
    ``overrides`` (SuctionGraspParams fields) last."""
    if sensing not in SENSING_MODES:
        raise ValueError(f'sensing must be one of {SENSING_MODES}, got {sensing!r}')
    sensor = NOISY_SENSOR_GRASP_PARAMS if sensing == 'realistic' else {}
    return SuctionGraspParams(**{'workcell': scene_kind, **sensor, **(overrides or {})})


def first_frame_judge(oracle, detect: Callable[[RGBDFrame], np.ndarray], map_params: MapParams,
                      episode: ExecutiveParams) -> Callable[[RGBDFrame], bool]:
    """frame -> whether an episode whose first frame this is finds a grasp at once (the start-view sampler's
    rejection test; module docstring). oracle: a ``SimGraspOracle``; detect: the episode's detector; map_params /
    episode: its map and loop parameters (the map gets the resolution the loop's rule sets after the first frame)."""
    def graspable(frame: RGBDFrame) -> bool:
        mask = detect(frame)
        occupancy = None
        # no map for a frame without the target in view: the planarity planner answers 'not_visible' before using it
        if getattr(oracle, 'uses_map', False) and mask.any():
            res = resolution_after_first_frame(True, episode) or map_params.resolution_m
            occupancy = make_map(dataclasses.replace(map_params, resolution_m=res))
            occupancy.insert_scan(depth_to_world_points(frame.depth_m, frame.intrinsics, frame.T_world_camera),
                                  np.array(frame.T_world_camera[:3, 3]))
        return oracle.plan(frame, mask=mask, occupancy=occupancy).status == 'ok'
    return graspable
