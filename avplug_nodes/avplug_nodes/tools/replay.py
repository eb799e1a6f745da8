"""Replay determinism (issue 7): rerun mapper + detector + planner cores over a recorded episode, no simulator.

``replay_views(bag_path, params) -> list[View]`` reads the bag's camera topics, keeps each frame once (frames are
identified by their header stamp: sim_bridge's idle-rate republication repeats a stamp, and the graph nodes skip a
stamp they already processed), and replays the episode's planning calls in order with the ROS-free cores:

* map: ``OccupancyMap`` with the ``octree_mapper`` node's defaults (``ReplayParams.map_params``, a ``MapParams``) at
  the resolution of the seed's rule like the graph (``resolution_rule='seed'``: ``episode.choose_resolution`` on
  whether the episode's first frame has target points; ``'fixed'``: ``map_params.resolution_m``); each frame's cloud
  (POINTS_TOPIC, optical frame; DEPTH_IMAGE_TOPIC + DEPTH_CAMERA_INFO_TOPIC when no cloud was recorded) is moved to
  world with the CAMERA_POSE_TOPIC pose of the same stamp and inserted with the camera origin, in stamp order;
* target points: ``HsvTargetDetector`` on the colour image (``mask_source='hsv'``) or the simulator's ground-truth
  mask SIM_TARGET_MASK_TOPIC (``'ground_truth'``), then ``target_points_world`` with the frame's depth and pose;
* planner: ``policies.make_view_planner`` (AVPLUG, GridSearch, ...) on the map as the planner node receives it (its 3-state
  ``to_states`` copy), reset with the episode's initial view and a ``numpy.random.default_rng(seed)`` like the
  ``view_planner`` node.

Which frames and calls: one plan per PLANNER_STATUS_TOPIC message whose status says the planner ran ('ok',
'zero_gain', 'exhausted'), with every frame whose stamp is <= that status's ``stamp_ns`` in the map; after a
'zero_gain' plan the map is reset (the executive's recovery), and later plans only see later frames. Frames older
than the episode's first observation (the executive's status ``last_event`` 'observed' ``stamp_ns``; the fresh start
resets the map before it) are left out. The returned list holds the best view of each plan that returned one, the
same views the planner published on CHOSEN_VIEW_TOPIC (``recorded_views(bag_path)``).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Optional, Union

import numpy as np

from avplug_msgs_py import names
from avplug_nodes.core.episode import RESOLUTION_RULES, ExecutiveParams, choose_resolution
from avplug_nodes.core.occupancy_map import MapParams
from avplug_nodes.core.sphere import SCENE_SPHERES, View

PLANNER_RAN = ('ok', 'zero_gain', 'exhausted')


@dataclass
class ReplayParams:
    """What the graph ran with: scene (sphere V), policy, planner seed, map and detector settings.

    start_stamp_ns: frames older than this are left out (None: from the executive's status in the bag, else all).
    """

    scene: str = 'tabletop'
    policy: str = 'avplug'
    seed: int = 0
    mask_source: str = 'hsv'  # 'hsv' | 'ground_truth'
    map_params: MapParams = field(default_factory=MapParams)  # the octree_mapper node's defaults
    episode_params: ExecutiveParams = field(default_factory=ExecutiveParams)  # its resolution rule
    avplug_params: Optional[object] = None  # AvplugParams; None = defaults
    grasp_params: Optional[object] = None  # the grasp planner's SuctionGraspParams (the gain's tests); None = defaults
    hsv_params: Optional[object] = None  # HsvParams; None = defaults
    grid_step_deg: float = 5.0
    target: str = 'a19_bulb'  # the packaged target model (avplug_nodes.target_models), as the view_planner's
    target_mesh_path: Optional[str] = None  # another mesh file instead; None = the packaged ``target``
    start_stamp_ns: Optional[int] = None
    resolution_rule: str = 'seed'  # 'seed' (arm_executive's default) | 'fixed'; overrides episode_params'


@dataclass
class _Frame:
    stamp_ns: int
    T_world_camera: Optional[np.ndarray] = None
    cloud: object = None
    color: object = None
    depth: object = None
    info: object = None
    gt_mask: object = None


def _as_params(params: Union[ReplayParams, dict, None]) -> ReplayParams:
    if params is None:
        return ReplayParams()
    if isinstance(params, ReplayParams):
        return params
    unknown = set(params) - set(ReplayParams.__dataclass_fields__)
    if unknown:
        raise ValueError(f'replay params: unknown keys {sorted(unknown)}')
    return replace(ReplayParams(), **params)


def load_episode(bag_path) -> tuple[dict, list[dict], list[dict]]:
    """Frames by stamp (first copy of each), planner status JSONs and executive status JSONs, in bag order."""
    from avplug_msgs_py.pose import pose_stamped_to_matrix
    from avplug_msgs_py.status import string_msg_to_json
    from rclpy.serialization import deserialize_message

    from avplug_nodes.tools.bag import header_stamp_ns, message_class, read_bag_raw

    slots = {names.POINTS_TOPIC: 'cloud', names.COLOR_IMAGE_TOPIC: 'color', names.DEPTH_IMAGE_TOPIC: 'depth',
             names.DEPTH_CAMERA_INFO_TOPIC: 'info', names.SIM_TARGET_MASK_TOPIC: 'gt_mask'}
    planner_status = getattr(names, 'PLANNER_STATUS_TOPIC', None)
    topics = list(slots) + [names.CAMERA_POSE_TOPIC, names.EXECUTIVE_STATUS_TOPIC]
    if planner_status:
        topics.append(planner_status)
    frames: dict[int, _Frame] = {}
    plans: list[dict] = []
    executive: list[dict] = []
    classes: dict[str, type] = {}
    for topic, type_name, data, _t in read_bag_raw(bag_path, topics):
        cls = classes.get(type_name) or classes.setdefault(type_name, message_class(type_name))
        if topic in (planner_status, names.EXECUTIVE_STATUS_TOPIC):
            (plans if topic == planner_status else executive).append(
                string_msg_to_json(deserialize_message(data, cls)))
            continue
        # idle-rate republication repeats frames: read the stamp from the bytes, decode only a frame's first copy
        stamp = header_stamp_ns(data)
        frame = frames.setdefault(stamp, _Frame(stamp))
        if topic == names.CAMERA_POSE_TOPIC:
            if frame.T_world_camera is None:
                msg = deserialize_message(data, cls)
                frame.T_world_camera = pose_stamped_to_matrix(msg, expected_frame=names.WORLD_FRAME)
        elif getattr(frame, slots[topic]) is None:
            msg = deserialize_message(data, cls)
            setattr(frame, slots[topic], msg)
    # like target_detector: a frame without camera info of its own stamp uses the latest earlier one (static K)
    latest_info = None
    for stamp in sorted(frames):
        if frames[stamp].info is None:
            frames[stamp].info = latest_info
        latest_info = frames[stamp].info
    return frames, plans, executive


def episode_start_stamp(executive_status: list[dict]) -> Optional[int]:
    """Stamp of the episode's first observed frame, from the executive's status JSONs (None when not recorded)."""
    for st in executive_status:
        ev = st.get('last_event') or {}
        if ev.get('event') == 'observed' and ev.get('stamp_ns') is not None:
            return int(ev['stamp_ns'])
    return None


def recorded_views(bag_path) -> list[View]:
    """The views the graph's planner chose (CHOSEN_VIEW_TOPIC), in order."""
    from avplug_msgs_py.pose import pose_stamped_to_matrix
    from avplug_nodes.tools.bag import read_bag

    return [View.from_pose(pose_stamped_to_matrix(m)) for _, m, _ in read_bag(bag_path, [names.CHOSEN_VIEW_TOPIC])]


class _Cores:
    """Mapper + detector + planner cores configured like the graph's nodes."""

    def __init__(self, p: ReplayParams):
        from avplug_nodes.core.occupancy_map import make_map
        from avplug_nodes.core.policies import make_view_planner

        if p.scene not in SCENE_SPHERES:
            raise ValueError(f'replay params scene: expected one of {sorted(SCENE_SPHERES)}, got {p.scene!r}')
        self.p = p
        self.sphere = SCENE_SPHERES[p.scene]
        if p.resolution_rule not in RESOLUTION_RULES:
            raise ValueError(f"replay params resolution_rule: expected one of {', '.join(RESOLUTION_RULES)}, got "
                             f"{p.resolution_rule!r}")
        self.map = make_map(p.map_params)
        self.resolution_decided = p.resolution_rule == 'fixed'
        self.detector = None
        if p.mask_source == 'hsv':
            from avplug_nodes.core.target_detection import HsvParams, HsvTargetDetector
            self.detector = HsvTargetDetector(p.hsv_params or HsvParams())
        elif p.mask_source != 'ground_truth':
            raise ValueError(f"replay params mask_source: expected 'hsv' or 'ground_truth', got {p.mask_source!r}")
        mesh = None
        if p.policy == 'avplug':
            from avplug_nodes import target_models

            try:
                mesh = target_models.load_mesh(p.target_mesh_path or target_models.model_path(p.target))
            except (ValueError, FileNotFoundError) as exc:
                raise ValueError(f'replay params target: {exc}') from None
        from avplug_nodes.core.view_planner import AvplugParams
        try:
            from avplug_nodes.core.suction_grasp import SuctionGraspParams

            self.planner = make_view_planner(p.policy, self.sphere, mesh, p.avplug_params or AvplugParams(),
                                             p.grid_step_deg, grasp_params=p.grasp_params or SuctionGraspParams())
        except ValueError as exc:
            raise ValueError(f'replay params policy: {exc}') from None

    def decide_resolution(self, target_visible: bool) -> float:
        """The seed rule at the episode's first frame (the episode loop's ``choose_resolution``): a fresh map."""
        from avplug_nodes.core.occupancy_map import make_map

        res = float(choose_resolution(bool(target_visible), self.p.episode_params))
        self.map = make_map(replace(self.p.map_params, resolution_m=res))
        self.resolution_decided = True
        return res

    def insert(self, f: _Frame) -> None:
        from avplug_msgs_py.camera_model import transform_points
        from avplug_msgs_py.point_cloud2 import cloud_to_xyz

        if f.T_world_camera is None:
            return  # the mapper cannot insert a cloud without its pose either
        if f.cloud is not None:
            pts = cloud_to_xyz(f.cloud, remove_nans=True)
            if f.cloud.header.frame_id != names.WORLD_FRAME:
                pts = transform_points(f.T_world_camera, pts)
        elif f.depth is not None and f.info is not None:
            from avplug_msgs_py.camera_info import camera_info_to_intrinsics
            from avplug_msgs_py.camera_model import depth_to_world_points
            from avplug_msgs_py.image import image_to_depth_m
            pts = depth_to_world_points(image_to_depth_m(f.depth), camera_info_to_intrinsics(f.info),
                                        f.T_world_camera)
        else:
            return
        if len(pts):
            self.map.insert_scan(pts, f.T_world_camera[:3, 3])

    def target_points(self, f: _Frame) -> Optional[np.ndarray]:
        from avplug_msgs_py.camera_info import camera_info_to_intrinsics
        from avplug_msgs_py.image import image_to_array, image_to_depth_m, image_to_rgb
        from avplug_nodes.core.target_detection import target_points_world

        if f.depth is None or f.info is None or f.T_world_camera is None:
            return None
        if self.detector is not None:
            if f.color is None:
                return None
            mask = self.detector.detect(image_to_rgb(f.color))
        else:
            if f.gt_mask is None:
                return None
            mask = image_to_array(f.gt_mask) > 0
        return np.asarray(target_points_world(mask, image_to_depth_m(f.depth), camera_info_to_intrinsics(f.info),
                                               f.T_world_camera), dtype=np.float64)

    def plan(self, current: View, points: np.ndarray, rng: np.random.Generator):
        from avplug_nodes.core.occupancy_map import OccupancyMap

        m = self.map
        wire = OccupancyMap.from_states(m.to_states(), m.origin_m, m.resolution_m)  # what the planner node gets
        return self.planner.plan(wire, points, current, rng)


def replay_views(bag_path, params: Union[ReplayParams, dict, None] = None) -> list[View]:
    """The views mapper + detector + planner cores choose over a recorded episode (module docstring)."""
    return replay_episode(bag_path, params)['views']


def replay_episode(bag_path, params: Union[ReplayParams, dict, None] = None) -> dict:
    """Like ``replay_views`` with details: {'views', 'plans' (ViewPlan per call), 'statuses' (recorded),
    'frames_used' (stamps inserted, per plan), 'resolution_m' (the map's)}."""
    p = _as_params(params)
    frames, statuses, executive = load_episode(bag_path)
    start = p.start_stamp_ns if p.start_stamp_ns is not None else episode_start_stamp(executive)
    cores = _Cores(p)
    stamps = sorted(s for s in frames if start is None or s >= start)
    inserted: set[int] = set()
    rng = np.random.default_rng(p.seed)
    points = np.zeros((0, 3))
    views, plans, used = [], [], []
    resolution_m = float(cores.map.resolution_m)
    first = True
    calls = [s for s in statuses if s.get('status') in PLANNER_RAN]
    for st in calls:
        stamp_ns = int(st.get('stamp_ns') or 0)
        new = [s for s in stamps if s not in inserted and (stamp_ns == 0 or s <= stamp_ns)]
        for s in new:
            pts = cores.target_points(frames[s])
            if not cores.resolution_decided:
                resolution_m = cores.decide_resolution(pts is not None and len(pts) > 0)
            cores.insert(frames[s])
            inserted.add(s)
            if pts is not None:
                points = pts  # the planner keeps the latest target points it received
        seen = [s for s in stamps if s in inserted and frames[s].T_world_camera is not None]
        if not seen:
            raise ValueError(f'replay: no camera frame with a pose at or before plan stamp {stamp_ns}')
        current = View.from_pose(frames[seen[-1]].T_world_camera)
        if first:
            cores.planner.reset(current)
            first = False
        plan = cores.plan(current, points, rng)
        plans.append(plan)
        used.append(new)
        if plan.views:
            views.append(plan.views[0])
        if plan.status == 'zero_gain':
            cores.map.reset()  # the executive's recovery: map reset, plan again on what comes next
    return {'views': views, 'plans': plans, 'statuses': calls, 'frames_used': used, 'resolution_m': resolution_m}


CAMERA_REPLAY_TOPICS = (names.DEPTH_CAMERA_INFO_TOPIC, names.CAMERA_POSE_TOPIC, names.COLOR_IMAGE_TOPIC,
                        names.DEPTH_IMAGE_TOPIC, names.POINTS_TOPIC, names.SIM_TARGET_MASK_TOPIC)


def raw_camera_frames(bag_path, topics=CAMERA_REPLAY_TOPICS) -> dict[int, list[tuple[str, bytes]]]:
    """Header stamp (ns) -> [(topic, recorded CDR bytes)], the first copy of each topic of each frame, in ``topics``
    order (camera info and pose first, so a node pairing a frame has them when the images arrive). What a graph-level
    replay republishes frame by frame (with ``bag.bag_qos_to_rclpy`` of the recorded QoS, like ``avplug-bag play``)."""
    from avplug_nodes.tools.bag import header_stamp_ns, read_bag_raw

    order = {t: i for i, t in enumerate(topics)}
    frames: dict[int, dict[str, bytes]] = {}
    for topic, _type, data, _t in read_bag_raw(bag_path, list(topics)):
        frames.setdefault(header_stamp_ns(data), {}).setdefault(topic, data)
    return {s: sorted(parts.items(), key=lambda kv: order[kv[0]]) for s, parts in sorted(frames.items())}
