"""The AVPLUG episode in one process: :class:`InProcessEpisodeIO` over ``SimWorld`` and the ROS-free cores, and
``run_rollouts`` — the benchmark rollouts of one scene, every policy from the same settled state (the seed's §4
"Simulation Results" protocol).

``InProcessEpisodeIO`` does exactly what the node graph does for one frame, without DDS in between:
``observe`` renders the current view (sim_bridge), deprojects the depth to world points and inserts them into the
occupancy map (octree_mapper), detects the target — the simulator's ground-truth mask by default, as the seed does in
simulation, or the HSV detector — and keeps its world points (target_detector); ``plan_grasp`` asks the grasp oracle
(``grasp_oracle.SimGraspOracle``: the seed's Dex-Net 3.0 oracle on the true scene, or the suction_grasp_planner's
planarity planner on the frame); ``plan_view`` runs AVPLUG or GridSearch on the map
(view_planner); ``reset_map``, ``move_to`` and ``execute_grasp`` go to the map and the simulator. The loop itself is
``avplug_nodes.core.episode.run_episode``, the same one ``arm_executive`` runs; nothing here counts steps or distance.

Map resolution follows the seed (§4), applied by the episode loop (``episode.choose_resolution`` after the first
observation): 1 cm when the target is fully occluded from the initial view, 3 cm otherwise;
``set_map_resolution`` rebuilds the map with the frames since the last reset, as octree_mapper does.

A rollout record (one entry of ``results.json``, CONTRACT.md) holds ``scene, tier, target, policy, seed, oracle,
sensing, arm, grasp_found`` (a grasp cleared the threshold: the seed's success), ``success`` (found and executed: the
target lifted 0.3 m with no neighbour moved > 1 cm or tilted > 10 deg beyond a no-tool control; None without
execution), ``steps, distance_m, plan_ms, failure`` (``target``: the known target's kind, ``objects.TARGET_KINDS``, or
for a scene file its target entry's kind: builtin name or mesh file stem) and: ``index`` (rollout number in its
configuration), ``scene_file``,
``extraction_reason``, ``objects_disturbed`` (count), ``drifting`` (objects that moved on their own in the control),
``scene_settled``, ``recoveries``, ``resolution_m``, ``initially_visible``, ``initial_view`` and ``final_view``
({theta_deg, phi_deg, position, look_at}), ``grasp_quality``, ``plan_ms_median``, ``setup_s`` (building the scene and sampling its start view, shared by the
policies of one scene: ``run_rollouts``), ``wall_s`` (the rollout's episode and execution plus ``setup_s``).
Wall-clock fields (``plan_ms``, ``plan_ms_median``, ``setup_s``, ``wall_s``) are the only ones that differ
between reruns.
"""
from __future__ import annotations

import dataclasses
import os
import time
import traceback
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np

from avplug_msgs_py.camera_model import depth_to_world_points
from avplug_nodes.core.episode import ExecutiveParams, MoveOutcome, Observation, run_episode
from avplug_nodes.core.occupancy_map import MapParams, make_map
from avplug_nodes.core.policies import POLICIES, make_view_planner
from avplug_nodes.core.view_planner import AvplugParams
from avplug_nodes.core.sphere import View
from avplug_nodes.core.types import GraspPlanResult, RGBDFrame, SuctionGrasp, ViewPlan
from sim_bridge import robot_side
from sim_bridge.objects import TARGET_OBJECT
from sim_bridge.robot_side import target_detector
from sim_bridge.seeding import STREAM_INITIAL_VIEW, STREAM_PLANNER, derived_rng

ORACLES = ('dexnet3', 'planarity')
DEFAULT_ORACLE = 'dexnet3'  # the seed's simulation protocol
INJECT_FAILURES = ('raise', 'move', 'exit', 'sigint')


class InjectedFailure(RuntimeError):
    """Raised by the ``inject_failure`` test hook."""


@dataclass
class RolloutConfig:
    """One rollout: a seeded scene, a policy, and the episode parameters.

    scene: 'tabletop' | 'counter' (| 'physical_counter'); tier: 1..3; policy: a ``policies.POLICIES`` name; seed: scene
    seed (the scene, initial view and planner randomness all derive from it); target: the tier's known target
    (``objects.TARGET_KINDS``; the planner gets its mesh); scene_file: optional user scene file (it names its own
    target, whose mesh the planner gets; ``target`` is then only the record's label);
    max_steps: H; detector: 'ground_truth' (the seed's simulation) or 'hsv'; execute_grasp: execute and extract the
    found grasp; resolution_m: force a map resolution (None: the seed's 1 cm / 3 cm rule); planner_params /
    episode_params / grasp_params / map_params / detector_params: keyword overrides of AvplugParams /
    ExecutiveParams / SuctionGraspParams / MapParams / HsvParams; index: rollout number,
    recorded only; initial_view: {'position': [x, y, z], 'look_at': [x, y, 0]} to start from a given view instead of
    the sampled non-graspable one (constructed experiments such as the seed's Fig. 4.3); oracle: 'dexnet3' (the
    seed's simulation oracle, ``grasp_oracle``) or 'planarity' (the robot-side planner decides), for the episode and
    the start-view sampler alike; sensing / arm: the simulated sensor and arm (recorded).

    inject_failure (TEST HOOK, never for figures): 'raise' raises InjectedFailure from run_rollout after the scene is
    built (a crash outside the episode loop), 'move' raises it from the IO's first move (the loop records it), 'exit'
    hard-exits the process at the first move (a dying worker), 'sigint' sends SIGINT at the first move to the process
    that runs the benchmark (this one, or a worker's parent: a user's Ctrl-C in the middle of a rollout).
    """

    scene: str
    tier: int
    policy: str
    seed: int
    scene_file: Optional[str] = None
    max_steps: int = 212
    detector: str = 'ground_truth'
    execute_grasp: bool = True
    resolution_m: Optional[float] = None
    planner_params: dict = field(default_factory=dict)
    episode_params: dict = field(default_factory=dict)
    grasp_params: dict = field(default_factory=dict)
    map_params: dict = field(default_factory=dict)
    detector_params: dict = field(default_factory=dict)
    oracle: str = 'dexnet3'
    sensing: str = 'ideal'
    arm: str = 'floating'
    index: int = 0
    initial_view: Optional[dict] = None
    inject_failure: Optional[str] = None
    target: str = TARGET_OBJECT  # last: the positional order of the fields before it is unchanged

    @staticmethod
    def from_dict(d: dict) -> 'RolloutConfig':
        names = {f.name for f in dataclasses.fields(RolloutConfig)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f'unknown RolloutConfig fields: {sorted(unknown)}')
        return RolloutConfig(**d)


def first_frame_judge(oracle, cfg: RolloutConfig) -> Callable[[RGBDFrame], bool]:
    """The start-view sampler's rejection test for a rollout of ``cfg`` (``robot_side.first_frame_judge`` with the
    rollout's detector, map and loop parameters)."""
    map_params, episode = _episode_params(cfg)
    return robot_side.first_frame_judge(oracle, target_detector(cfg.detector, cfg.detector_params), map_params,
                                        episode)


class InProcessEpisodeIO:
    """``EpisodeIO`` over a ``SimWorld`` and the cores (see the module docstring).

    world: a built SimWorld; policy: a ``make_view_planner`` name; grasp_oracle: the ``SimGraspOracle`` that decides
    graspability (the seed's Dex-Net 3.0 oracle, or the robot-side planarity planner on the detector's mask); rng: the
    planner's Generator; detector: 'ground_truth' | 'hsv'; map_params: the map (its resolution until the episode's
    resolution rule sets one); grasp_rng: candidate sampling of the grasp planner — None (default) is the planner's
    own fixed sampling, the same one ``is_graspable`` uses, so the initial view the simulator rejected as
    non-graspable is non-graspable here too.
    """

    def __init__(self, world, policy: str, grasp_oracle, rng: np.random.Generator, detector: str = 'ground_truth',
                 map_params: MapParams = MapParams(), planner_params: Optional[dict] = None,
                 detector_params: Optional[dict] = None, grasp_rng: Optional[np.random.Generator] = None,
                 inject_failure: Optional[str] = None) -> None:
        self._detect = target_detector(detector, detector_params)
        self.world = world
        self.policy = policy
        self.grasp_oracle = grasp_oracle
        self.rng = rng
        self.grasp_rng = grasp_rng
        self.detector = detector
        self.map_params = map_params
        self.inject_failure = inject_failure
        self.occ_map = make_map(map_params)
        self._scans: list[tuple[np.ndarray, np.ndarray]] = []  # (world points, camera origin) since the last reset
        # the planner's known model: the scene's target mesh (a tier's built-in target, or a scene file's target entry,
        # a user mesh too), in its object frame
        self.target_model = world.target_mesh
        mesh = self.target_model if policy == 'avplug' else None
        # the graspability gain judges the seen surface as the grasp planner will (its sensor model included)
        self.view_planner = make_view_planner(policy, world.sphere, mesh, AvplugParams(**(planner_params or {})),
                                              grasp_params=grasp_oracle.planner.params)
        self._keeps_map = self.view_planner.uses_map or getattr(grasp_oracle, 'uses_map', False)
        self._planner_reset = False
        self.frame: Optional[RGBDFrame] = None
        self.mask: Optional[np.ndarray] = None
        self.target_points_world = np.zeros((0, 3), dtype=np.float32)
        self.moves = 0

    @property
    def resolution_m(self) -> float:
        return float(self.occ_map.resolution_m)

    # --- EpisodeIO -------------------------------------------------------------------------------------------
    def observe(self) -> Observation:
        from avplug_nodes.core.target_detection import target_points_world

        view = self.world.current_view
        frame: RGBDFrame = self.world.render(view)
        mask = self._detect(frame)
        visible = bool(mask.any())
        if not self._planner_reset:  # the episode's initial view
            self.view_planner.reset(view)
            self._planner_reset = True
        if self._keeps_map:  # only AVPLUG / NBV and the map-aware planarity planner read it
            points = depth_to_world_points(frame.depth_m, frame.intrinsics, frame.T_world_camera)
            origin = np.array(frame.T_world_camera[:3, 3])
            self.occ_map.insert_scan(points, origin)
            self._scans.append((points, origin))
            scan_points = len(points)
        else:  # GridSearch and Random: no deprojection (a third of their step), only the count the record keeps
            with np.errstate(invalid='ignore'):
                scan_points = int(np.count_nonzero(np.isfinite(frame.depth_m) & (frame.depth_m > 0)))
        self.target_points_world = (target_points_world(mask, frame.depth_m, frame.intrinsics, frame.T_world_camera)
                                    if visible else np.zeros((0, 3), dtype=np.float32))
        self.frame, self.mask = frame, mask
        return Observation(stamp_ns=int(frame.stamp_ns), view=view, target_visible=visible,
                           num_target_points=int(len(self.target_points_world)),
                           info={'mask_pixels': int(mask.sum()), 'scan_points': scan_points})

    def plan_grasp(self) -> GraspPlanResult:
        return self.grasp_oracle.plan(self.frame, mask=self.mask, rng=self.grasp_rng,
                                      occupancy=self.occ_map if self._keeps_map else None)

    def note_refused(self, view: View) -> None:
        """The arm refused ``view``: the planner leaves it out from now on (``episode.note_refused``)."""
        hook = getattr(self.view_planner, 'note_refused', None)
        if callable(hook):
            hook(view)

    def plan_view(self) -> ViewPlan:
        return self.view_planner.plan(self.occ_map, self.target_points_world, self.world.current_view, self.rng)

    def reset_map(self) -> None:
        self.occ_map.reset()
        self._scans.clear()

    def set_map_resolution(self, resolution_m: float) -> None:
        """Rebuild the map at ``resolution_m`` with the frames since the last reset (as octree_mapper does)."""
        self.map_params = dataclasses.replace(self.map_params, resolution_m=float(resolution_m))
        self.occ_map = make_map(self.map_params)
        for points, origin in self._scans:
            self.occ_map.insert_scan(points, origin)

    def move_to(self, view: View) -> MoveOutcome:
        self.moves += 1
        if self.inject_failure == 'move':
            raise InjectedFailure(f'injected failure at move {self.moves} (test hook)')
        if self.inject_failure == 'exit':
            os._exit(86)  # test hook: a worker dying without a Python traceback
        if self.inject_failure == 'sigint':  # test hook: Ctrl-C of the benchmark mid-rollout
            import multiprocessing
            import signal

            os.kill(os.getpid() if multiprocessing.parent_process() is None else os.getppid(), signal.SIGINT)
        out = self.world.move_to(view)
        ok = bool(getattr(out, 'ok', getattr(out, 'success', out)))
        return MoveOutcome(ok=ok, reason='' if ok else str(getattr(out, 'reason', 'refused')))

    def execute_grasp(self, grasp: SuctionGrasp) -> dict:
        r = self.world.execute_grasp(grasp)
        out = r.to_dict() if hasattr(r, 'to_dict') else dict(r)
        out.pop('trajectory', None)  # tool poses: bulky, and not part of the record
        return out


def _view_record(sphere, view: Optional[View]) -> Optional[dict]:
    if view is None:
        return None
    theta, phi = view.angles_deg()
    return {'theta_deg': round(theta, 4), 'phi_deg': round(phi, 4),
            'position': [float(v) for v in view.position], 'look_at': [float(v) for v in view.look_at]}


def _base_record(cfg: RolloutConfig | dict) -> dict:
    c = cfg if isinstance(cfg, dict) else dataclasses.asdict(cfg)
    return {'scene': c['scene'], 'tier': int(c['tier']), 'target': c.get('target') or TARGET_OBJECT,
            'policy': c['policy'], 'seed': int(c['seed']),
            'oracle': c.get('oracle', DEFAULT_ORACLE), 'sensing': c.get('sensing', 'ideal'),
            'arm': c.get('arm', 'floating'), 'detector': c.get('detector', 'ground_truth'),
            'index': int(c.get('index', 0)), 'scene_file': c.get('scene_file')}


def failure_record(cfg: RolloutConfig | dict, reason: str) -> dict:
    """The record of a rollout that ended before an episode result: a failure with ``reason``."""
    return {**_base_record(cfg), 'grasp_found': False, 'success': False, 'steps': None, 'distance_m': None,
            'plan_ms': [], 'failure': reason, 'extraction_reason': None, 'objects_disturbed': None, 'recoveries': 0}


SHARED_FIELDS = ('scene', 'tier', 'target', 'seed', 'scene_file', 'oracle', 'sensing', 'arm', 'grasp_params',
                 'initial_view', 'index')  # what the rollouts of one group (``run_rollouts``) must agree on


def _as_config(cfg: RolloutConfig | dict) -> RolloutConfig:
    cfg = RolloutConfig.from_dict(cfg) if isinstance(cfg, dict) else cfg
    if cfg.policy not in POLICIES:
        raise ValueError(f'policy must be one of {POLICIES}, got {cfg.policy!r}')
    if cfg.oracle not in ORACLES:
        raise ValueError(f'oracle must be one of {ORACLES}, got {cfg.oracle!r}')
    if cfg.scene_file is None:
        from sim_bridge.scene import check_target

        check_target(cfg.target)
    if cfg.inject_failure not in (None,) + INJECT_FAILURES:
        raise ValueError(f'inject_failure must be one of {INJECT_FAILURES}, got {cfg.inject_failure!r}')
    return cfg


def _crash(cfg: RolloutConfig | dict, exc: BaseException, t0: float) -> dict:
    first_line = (str(exc).splitlines() or [''])[0]
    rec = failure_record(cfg, f'crash: {type(exc).__name__}: {first_line}')
    lines = ''.join(traceback.format_exception(type(exc), exc, exc.__traceback__, limit=6)).splitlines()
    rec['traceback'] = lines[-12:]
    rec['wall_s'] = time.perf_counter() - t0
    return rec


def run_rollouts(cfgs: list[RolloutConfig | dict], catch: bool = False) -> list[dict]:
    """The rollouts of one scene: build the seeded scene once, sample its non-graspable initial view once, and run
    each config's policy from that same settled state (``SimWorld.checkpoint`` / ``restore`` before every episode,
    the first included, so a policy's record does not depend on which others share the group). The configs must
    agree on ``SHARED_FIELDS``.

    Returns one record per config (module docstring), in order; ``setup_s`` in each is the shared scene building and
    start-view sampling, ``wall_s`` the rollout's own episode and execution plus ``setup_s``. A scene that never
    settled is not used: every record is a failure saying so (they all face the same scene). Exceptions outside the
    episode loop propagate, or with ``catch`` become crash records (``run_rollout_safe``).
    """
    t_group = time.perf_counter()
    configs = []
    for cfg in cfgs:
        try:
            configs.append(_as_config(cfg))
        except Exception as exc:  # noqa: BLE001
            if not catch:
                raise
            configs.append(exc)
    valid = [c for c in configs if isinstance(c, RolloutConfig)]
    if not valid:
        return [_crash(c, e, t_group) for c, e in zip(cfgs, configs)]
    first = dataclasses.asdict(valid[0])
    for c in valid[1:]:
        d = dataclasses.asdict(c)
        differ = [k for k in SHARED_FIELDS if d[k] != first[k]]
        if differ:
            raise ValueError(f'run_rollouts: the configs of one group differ in {differ}')
    from sim_bridge.grasp_oracle import SimGraspOracle
    from sim_bridge.world import SceneConfig, SimWorld  # SceneConfig is re-exported there

    base = valid[0]
    out: list[Optional[dict]] = [None] * len(configs)
    try:
        world = SimWorld(SceneConfig(base.scene, base.tier, base.seed, scene_file=base.scene_file,
                                     sensing=base.sensing, arm_mode=base.arm,
                                     target=base.target if base.scene_file is None else TARGET_OBJECT))
    except Exception as exc:  # noqa: BLE001
        if not catch:
            raise
        return [_crash(c if isinstance(c, RolloutConfig) else cfgs[i], exc, t_group) for i, c in enumerate(configs)]
    try:
        checkpoint, initial_view, setup_error = None, None, None
        try:
            if world.scene.settled:
                planarity = robot_side.robot_grasp_params(world.scene.scene_kind, base.sensing, base.grasp_params)
                oracle = SimGraspOracle(world, base.oracle, planarity=planarity)
                if base.initial_view is not None:
                    initial_view = View.from_arrays(base.initial_view['position'],
                                                    base.initial_view.get('look_at', (0, 0, 0)))
                else:  # seed §4: rejection sampling until a non-graspable view, judged as the episode's first
                    # grasp plan will judge the very frame it starts from (SimWorld.sample_initial_view)
                    initial_view = world.sample_initial_view(first_frame_judge(oracle, base),
                                                             derived_rng(base.seed, STREAM_INITIAL_VIEW))
                if world.current_view != initial_view:
                    moved = world.move_to(initial_view)
                    if not moved.ok:
                        raise RuntimeError(f'the initial view was refused: {moved.reason}')
                checkpoint = world.checkpoint()
        except Exception as exc:  # noqa: BLE001
            if not catch:
                raise
            setup_error = exc
        setup_s = time.perf_counter() - t_group
        for i, cfg in enumerate(configs):
            t0 = time.perf_counter()
            if not isinstance(cfg, RolloutConfig):
                out[i] = _crash(cfgs[i], cfg, t0)
            elif setup_error is not None:
                out[i] = _crash(cfg, setup_error, t0)
            elif not world.scene.settled:
                out[i] = failure_record(cfg, f'scene did not settle: {", ".join(world.scene.unsettled)} still moving')
                out[i].update(scene_settled=False, setup_s=setup_s, wall_s=setup_s)
            else:
                try:
                    world.restore(checkpoint)
                    out[i] = _run_episode(world, oracle, initial_view, cfg)
                except Exception as exc:  # noqa: BLE001
                    if not catch:
                        raise
                    out[i] = _crash(cfg, exc, t0)
                out[i]['setup_s'] = setup_s
                out[i]['wall_s'] = out[i].get('wall_s', 0.0) + setup_s
    finally:
        world.close()
    return out  # type: ignore[return-value]


def _episode_params(cfg: RolloutConfig) -> tuple[MapParams, ExecutiveParams]:
    """The map's and the episode loop's parameters of a rollout (a forced resolution: the map has it from the start,
    the rule is off)."""
    map_params = MapParams(**cfg.map_params)
    episode = ExecutiveParams(**{'max_steps': cfg.max_steps, 'execute_grasp': cfg.execute_grasp,
                                 **cfg.episode_params})
    if cfg.resolution_m is not None:
        map_params = dataclasses.replace(map_params, resolution_m=float(cfg.resolution_m))
        episode = dataclasses.replace(episode, resolution_rule='fixed')
    return map_params, episode


def _run_episode(world, oracle, initial_view: View, cfg: RolloutConfig) -> dict:
    """One policy's episode from the world's current (restored) state; its record (``wall_s``: this episode)."""
    t0 = time.perf_counter()
    if cfg.inject_failure == 'raise':
        raise InjectedFailure(f'injected failure in rollout {cfg.index} (test hook)')
    map_params, episode = _episode_params(cfg)
    io = InProcessEpisodeIO(world, cfg.policy, oracle, derived_rng(cfg.seed, STREAM_PLANNER),
                            detector=cfg.detector, map_params=map_params, planner_params=cfg.planner_params,
                            detector_params=cfg.detector_params, inject_failure=cfg.inject_failure)
    result = run_episode(io, world.sphere, episode)
    outcome = result.grasp_outcome
    return {
        **_base_record(cfg), 'target': world.scene.target.kind,
        'grasp_found': bool(result.grasp_found), 'success': result.success,
        'steps': int(result.steps), 'distance_m': float(result.distance_m),
        'plan_ms': [float(v) for v in result.plan_ms], 'failure': result.failure,
        'extraction_reason': None if outcome is None else outcome.get('reason'),
        'objects_disturbed': None if outcome is None else len(outcome.get('disturbed') or []),
        'drifting': None if outcome is None else list(outcome.get('drifting') or []),
        'recoveries': int(result.recoveries), 'refusals': int(result.refusals), 'scene_settled': True,
        'resolution_m': io.resolution_m, 'initially_visible': result.target_initially_visible,
        'initial_view': _view_record(world.sphere, result.views[0] if result.views else initial_view),
        'final_view': _view_record(world.sphere, result.views[-1] if result.views else None),
        'grasp_quality': None if result.grasp is None else float(result.grasp.quality),
        'plan_ms_median': result.plan_ms_median,
        'wall_s': time.perf_counter() - t0,
    }


def run_rollout(cfg: RolloutConfig | dict) -> dict:
    """One rollout (``run_rollouts`` of a group of one). Exceptions outside the episode loop propagate (see
    ``run_rollout_safe``); the loop turns IO exceptions into failures itself."""
    return run_rollouts([cfg])[0]


def run_rollout_safe(cfg: RolloutConfig | dict) -> dict:
    """``run_rollout`` that never raises: a crash becomes a failed record, ``failure = 'crash: <Type>: <msg>'``,
    with the last traceback lines in ``traceback``."""
    return run_rollouts([cfg], catch=True)[0]


def run_rollout_dict(**kwargs: Any) -> dict:
    """Convenience: ``run_rollout(RolloutConfig(**kwargs))``."""
    return run_rollout(RolloutConfig(**kwargs))
