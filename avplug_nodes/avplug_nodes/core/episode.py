"""The ONE episode loop of AVPLUG (seed §3, §4): observe -> plan a grasp -> done, or plan a view -> move -> observe ...

ROS-free. ``run_episode(io, sphere, ...)`` drives an :class:`EpisodeIO`; ``arm_executive`` implements it over ROS
services and topics, the benchmark in-process over the simulator (``sim_bridge.inprocess``). Steps, the distance
travelled on V, plan times and failures are counted here and nowhere else.

Semantics (CONTRACT.md):
* ``grasp_found``: a grasp cleared the threshold (the seed's success). ``success``: found **and** executed — the
  target extracted (``io.execute_grasp``'s outcome ``success``: lifted 0.3 m, no neighbour moved > 1 cm or tilted
  > 10 deg beyond a no-tool control); None when execution is off (not measured).
* ``steps`` counts views visited after the initial one until a grasp is planned (the seed's "steps to success"); a
  grasp found from the initial view has ``steps == 0``.
* A grasp counts only when the planner's status is ``'ok'`` AND its best grasp clears the quality threshold AND is
  collision-free (the loop re-checks; an inconsistent answer is logged as an event and treated as no grasp).
* ``ViewPlan.status == 'zero_gain'`` -> recovery: reset the map and plan again, once in this step (counted in
  ``recoveries``). Still no view (zero gain again, ``'exhausted'``, or an empty ranking) -> failure ``'no view left'``.
* Before moving for the (H+1)-th time the episode fails with ``'step limit H reached'``.
* A refused move (the arm cannot reach the view: IK, joint limits, collision) -> the next-ranked view of the same
  plan, up to ``max_move_attempts`` views; every refused view is reported to the IO (``note_refused``, so the
  planner never offers it again); when a whole plan is refused the loop plans again (``refusal_replans`` times, not
  a step: the camera did not move), then fails naming the refusal reasons. A refused view is never counted as
  visited; ``refusals`` counts them.
* Any exception raised by the IO ends the episode with a failure naming the stage and the exception (timeouts
  included); the loop itself never waits, so it cannot hang as long as every IO call is bounded.
* ``plan_ms`` gets one entry per view-planning call (recovery re-plans included): the planner's own compute time
  ``ViewPlan.timings_ms['total']`` when the IO reports it, else the wall time of ``io.plan_view()``.
* Map resolution (seed §4, ``ExecutiveParams.resolution_rule``): with ``'seed'``, right after the first observation
  the loop knows whether the target is visible and calls ``io.set_map_resolution(choose_resolution(...))`` — 1 cm
  when the target starts fully occluded, 3 cm otherwise — before anything plans on the map; ``'fixed'`` leaves the
  IO's map as it is. This is the one place the rule lives (the ROS executive, the benchmark and the bag replay all
  run this loop).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Optional, Protocol, runtime_checkable

import numpy as np

from avplug_nodes.core.params import check_fields, param
from avplug_nodes.core.sphere import View, ViewSphere, geodesic_distance
from avplug_nodes.core.types import GraspPlanResult, SuctionGrasp, ViewPlan
from avplug_msgs_py.plain import to_plain

DEFAULT_MAX_STEPS = 212  # seed §4: H = 212, the number of grid points of the countertop environment
RESOLUTION_RULES = ('seed', 'fixed')


@dataclass(frozen=True)
class ExecutiveParams:
    """The episode's parameters (seed §4), the same for the ROS executive and the in-process benchmark."""

    max_steps: int = param(DEFAULT_MAX_STEPS, 'H: the most views visited after the initial one (seed: 212)', low=0)
    execute_grasp: bool = param(True, 'approach, suction and extraction after a grasp is found')
    max_move_attempts: int = param(8, 'ranked views of one plan tried when moves are refused', low=1)
    refusal_replans: int = param(100, 'plans asked again when every tried view of a plan was refused (GridSearch '
                                      'plans one view at a time: a lattice row beyond the arm can be dozens)',
                                 low=0)
    episode_time_limit_s: float = param(0.0, 'whole-episode bound, checked between IO calls; 0 = none (s)', low=0.0)
    resolution_rule: str = param('seed', "'seed': 1 cm when the target starts fully occluded, else 3 cm (seed §4); "
                                         "'fixed': the map keeps its resolution", choices=RESOLUTION_RULES)
    resolution_full_m: float = param(0.01, 'map resolution when the target starts fully occluded (m, seed §4)',
                                     low=0.0, low_open=True)
    resolution_partial_m: float = param(0.03, 'map resolution when the target starts visible (m, seed §4)',
                                        low=0.0, low_open=True)

    def __post_init__(self) -> None:
        check_fields(self)


def choose_resolution(target_visible: bool, params: ExecutiveParams = ExecutiveParams()) -> float:
    """Map resolution (metres) of a new episode, seed §4: finer when the target starts fully occluded."""
    return params.resolution_partial_m if target_visible else params.resolution_full_m


def resolution_after_first_frame(target_visible: bool, params: ExecutiveParams) -> Optional[float]:
    """The resolution the loop sets after the first observation (``resolution_rule`` 'seed'), or None when the rule
    is off and the map keeps its own."""
    return float(choose_resolution(target_visible, params)) if params.resolution_rule == 'seed' else None

# failure reasons (prefixes; details follow after ': ')
FAILURE_NO_VIEW = 'no view left'
FAILURE_STEP_LIMIT = 'step limit {h} reached'
FAILURE_MOVE_REFUSED = 'move refused'
FAILURE_TIME_LIMIT = 'episode time limit {s:g} s reached'
FAILURE_INTERRUPTED = 'interrupted'
FAILURE_EXTRACTION = 'extraction failed'

# the keys under which a ViewPlan may report its own planning time (ms)
_PLAN_TIME_KEYS = ('total', 'total_ms', 'plan_ms')


@dataclass
class Observation:
    """The result of observing at the current view: the frame has been captured, inserted into the map, and the
    target detector has run on it.

    stamp_ns: stamp of the frame (int ns); view: the camera's actual view (p on V, c on the worksurface, world
    frame, metres); target_visible: whether the detector found target pixels; num_target_points: how many target
    points (world) the detector reported; info: anything else the IO wants to keep (for reports).
    """

    stamp_ns: int
    view: View
    target_visible: bool = False
    num_target_points: int = 0
    info: dict = field(default_factory=dict)


@dataclass
class MoveOutcome:
    """Answer of a move: ok, or refused with a reason (unreachable, collision, timeout...)."""

    ok: bool
    reason: str = ''


@runtime_checkable
class EpisodeIO(Protocol):
    """What the loop needs from the world. Every call must be bounded in time (raise ``TimeoutError`` otherwise)."""

    def observe(self) -> Observation:
        """Capture at the current view; return once the map includes the frame and the target was detected."""

    def plan_grasp(self) -> GraspPlanResult:
        """Plan a suction grasp on the latest observation."""

    def plan_view(self) -> ViewPlan:
        """Plan the next view on the current map (the policy is the IO's configuration)."""

    def reset_map(self) -> None:
        """Clear the occupancy map (recovery mode)."""

    def set_map_resolution(self, resolution_m: float) -> None:
        """Rebuild the map at ``resolution_m`` (metres) with the episode's frames so far; return once planning on the
        map would use it (called once, after the first observation, under the seed's resolution rule)."""

    def move_to(self, view: View) -> MoveOutcome:
        """Move the camera to ``view``; ok=False when refused (the camera did not move)."""

    def execute_grasp(self, grasp: SuctionGrasp) -> dict:
        """Approach, suction, extraction. Outcome keys: success, reason, disturbed, displacements (free-form)."""


def note_refused(io: EpisodeIO, view: View) -> None:
    """Tell the IO (and through it the planner) that the arm could not reach ``view``; an IO without
    ``note_refused`` (e.g. one whose planner runs elsewhere) is simply not told."""
    hook = getattr(io, 'note_refused', None)
    if callable(hook):
        hook(view)


@dataclass
class EpisodeResult:
    """Outcome of one episode. Distances in metres (geodesic on V), times in milliseconds."""

    grasp_found: bool = False
    success: Optional[bool] = False  # found and extracted; None when the grasp was not executed
    steps: int = 0
    distance_m: float = 0.0
    plan_ms: list = field(default_factory=list)
    failure: Optional[str] = None
    views: list = field(default_factory=list)  # View, the initial one first
    stamps_ns: list = field(default_factory=list)  # stamp of the frame observed at each entry of ``views``
    grasp: Optional[SuctionGrasp] = None
    grasp_plan: Optional[GraspPlanResult] = None
    grasp_outcome: Optional[dict] = None
    recoveries: int = 0
    refusals: int = 0  # moves the arm refused (views it could not reach; never counted as steps)
    resolution_m: Optional[float] = None  # what the seed's rule chose (None: 'fixed', the IO's own map)
    target_initially_visible: Optional[bool] = None
    events: list = field(default_factory=list)
    wall_s: float = 0.0

    @property
    def plan_ms_median(self) -> Optional[float]:
        return float(np.median(self.plan_ms)) if self.plan_ms else None

    def to_dict(self) -> dict:
        """JSON-ready dict: the CONTRACT fields (success, steps, distance_m, plan_ms, failure) and the rest."""
        g = self.grasp
        return {
            'grasp_found': bool(self.grasp_found),
            'success': None if self.success is None else bool(self.success),
            'steps': int(self.steps),
            'distance_m': float(self.distance_m),
            'plan_ms': [float(v) for v in self.plan_ms],
            'plan_ms_median': self.plan_ms_median,
            'failure': self.failure,
            'recoveries': int(self.recoveries),
            'refusals': int(self.refusals),
            'resolution_m': self.resolution_m,
            'target_initially_visible': self.target_initially_visible,
            'views': [{'position': list(v.position), 'look_at': list(v.look_at)} for v in self.views],
            'stamps_ns': [int(s) for s in self.stamps_ns],
            'grasp': None if g is None else {
                'contact_world': [float(v) for v in np.asarray(g.contact_world).reshape(3)],
                'approach_world': [float(v) for v in np.asarray(g.approach_world).reshape(3)],
                'quality': float(g.quality),
                'collision_free': bool(g.collision_free),
            },
            'grasp_outcome': to_plain(self.grasp_outcome),
            'wall_s': float(self.wall_s),
        }


def grasp_is_success(plan: GraspPlanResult) -> bool:
    """Status 'ok' and a best grasp with quality >= threshold and collision-free."""
    b = plan.best
    return (plan.status == 'ok' and b is not None and float(b.quality) >= float(plan.quality_threshold)
            and bool(b.collision_free))


def plan_time_ms(plan: ViewPlan, wall_ms: float) -> float:
    """The plan's own compute time when it reports one (finite, >= 0), else the measured wall time."""
    for key in _PLAN_TIME_KEYS:
        v = (plan.timings_ms or {}).get(key)
        if v is not None and math.isfinite(float(v)) and float(v) >= 0.0:
            return float(v)
    return float(wall_ms)


class _Stop(Exception):
    """Internal: ends the loop with a failure reason."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def run_episode(io: EpisodeIO, sphere: ViewSphere, params: ExecutiveParams = ExecutiveParams(),
                on_event: Optional[Callable[[dict], None]] = None,
                clock: Callable[[], float] = time.monotonic,
                interrupted: Optional[Callable[[], Optional[str]]] = None) -> EpisodeResult:
    """Run one episode to success or failure and return its :class:`EpisodeResult`.

    sphere: the view sphere V (its radius gives geodesic distances); params: H, grasp execution, refused-move
    attempts, the time limit and the resolution rule; on_event: called with every event dict (``{'event', 'step',
    't_s', ...}``) as it happens, e.g. to publish a status; interrupted: returns why the process is stopping
    (e.g. 'SIGTERM') or None — checked between IO calls and when an IO call fails, so an episode stopped from
    outside ends with ``failure = 'interrupted by <why> during <stage>'`` and keeps what it counted so far.
    """
    max_steps, max_move_attempts = params.max_steps, params.max_move_attempts
    time_limit_s = params.episode_time_limit_s or None
    res = EpisodeResult()
    t0 = clock()

    def emit(event: str, **data: Any) -> None:
        ev = {'event': event, 'step': res.steps, 't_s': round(clock() - t0, 6), **data}
        res.events.append(ev)
        if on_event is not None:
            try:
                on_event(ev)
            except Exception:  # a broken observer must not end the episode
                pass

    def check_interrupt(stage: str) -> None:
        why = interrupted() if interrupted is not None else None
        if why:
            raise _Stop(f'{FAILURE_INTERRUPTED} by {why} during {stage}')

    def check_time() -> None:
        if time_limit_s is not None and clock() - t0 > time_limit_s:
            raise _Stop(FAILURE_TIME_LIMIT.format(s=time_limit_s))

    def call(stage: str, fn: Callable, *args):
        check_interrupt(stage)
        check_time()
        try:
            return fn(*args)
        except _Stop:
            raise
        except Exception as exc:  # noqa: BLE001 — any IO failure becomes a precise reason, never a crash
            check_interrupt(stage)  # it failed because the process is stopping: say so, not the symptom
            if isinstance(exc, TimeoutError):
                raise _Stop(f'{stage} timed out: {exc}' if str(exc) else f'{stage} timed out') from exc
            raise _Stop(f'{stage} failed: {type(exc).__name__}: {exc}') from exc

    def observe() -> Observation:
        emit('observe')
        obs: Observation = call('observe', io.observe)
        if not isinstance(obs, Observation):
            raise _Stop(f'observe failed: returned {type(obs).__name__}, expected Observation')
        if res.views:
            res.distance_m += float(geodesic_distance(res.views[-1].p, obs.view.p, sphere.radius_m))
        res.views.append(obs.view)
        res.stamps_ns.append(int(obs.stamp_ns))
        emit('observed', stamp_ns=int(obs.stamp_ns), target_visible=bool(obs.target_visible),
             num_target_points=int(obs.num_target_points), position=list(obs.view.position),
             look_at=list(obs.view.look_at), distance_m=res.distance_m)
        return obs

    def plan_view() -> ViewPlan:
        emit('plan_view')
        w0 = time.perf_counter()
        plan: ViewPlan = call('plan view', io.plan_view)
        wall_ms = (time.perf_counter() - w0) * 1e3
        if not isinstance(plan, ViewPlan):
            raise _Stop(f'plan view failed: returned {type(plan).__name__}, expected ViewPlan')
        res.plan_ms.append(plan_time_ms(plan, wall_ms))
        emit('view_plan', status=plan.status, num_views=len(plan.views), plan_ms=res.plan_ms[-1],
             best=None if plan.best is None else list(plan.best.position))
        return plan

    def plan_with_recovery() -> ViewPlan:
        """A view plan; when no view gains anything, the seed's recovery: reset the map and plan once more."""
        plan = plan_view()
        if plan.status == 'zero_gain':
            res.recoveries += 1
            emit('recovery', reason='zero gain: resetting the map')
            call('reset map', io.reset_map)
            plan = plan_view()
            if plan.status == 'zero_gain':
                raise _Stop(f'{FAILURE_NO_VIEW}: zero gain after a map reset')
        return plan

    try:
        emit('start', max_steps=int(max_steps), sphere=sphere.name)
        first = observe()
        res.target_initially_visible = bool(first.target_visible)
        chosen = resolution_after_first_frame(bool(first.target_visible), params)
        if chosen is not None:
            res.resolution_m = chosen
            call('set map resolution', io.set_map_resolution, res.resolution_m)
            emit('map_resolution', resolution_m=res.resolution_m, target_visible=bool(first.target_visible))
        while True:
            emit('plan_grasp')
            gp: GraspPlanResult = call('plan grasp', io.plan_grasp)
            if not isinstance(gp, GraspPlanResult):
                raise _Stop(f'plan grasp failed: returned {type(gp).__name__}, expected GraspPlanResult')
            res.grasp_plan = gp
            ok = grasp_is_success(gp)
            emit('grasp_plan', status=gp.status, ok=ok,
                 quality=None if gp.best is None else float(gp.best.quality),
                 collision_free=None if gp.best is None else bool(gp.best.collision_free),
                 rejections=dict(gp.rejections))
            if gp.status == 'ok' and not ok:
                emit('grasp_inconsistent', reason='status ok but the best grasp fails the threshold or collides')
            if ok:
                res.grasp_found = True
                res.grasp = gp.best
                break
            if res.steps >= max_steps:
                raise _Stop(FAILURE_STEP_LIMIT.format(h=max_steps))

            plan = plan_with_recovery()
            if plan.status != 'ok' or not plan.views:
                raise _Stop(f'{FAILURE_NO_VIEW}: planner status {plan.status!r}, {len(plan.views)} views')

            refusals: list[str] = []
            moved = False
            for replan in range(params.refusal_replans + 1):
                if replan:  # every tried view of the last plan was refused: the planner knows them now
                    emit('replan_after_refusals', refused=len(refusals))
                    plan = plan_with_recovery()  # without the refused views nothing may gain: the seed's reset
                    if plan.status != 'ok' or not plan.views:
                        break
                for rank, view in enumerate(plan.views[:max_move_attempts]):
                    emit('move', rank=rank, position=list(view.position), look_at=list(view.look_at))
                    out: MoveOutcome = call('move', io.move_to, view)
                    if not isinstance(out, MoveOutcome):
                        raise _Stop(f'move failed: returned {type(out).__name__}, expected MoveOutcome')
                    if out.ok:
                        moved = True
                        break
                    refusals.append(out.reason or 'no reason given')
                    res.refusals += 1
                    emit('move_refused', rank=rank, reason=out.reason)
                    call('note refused', note_refused, io, view)
                if moved:
                    break
            if not moved:
                shown = '; '.join(f'view {i} ({r})' for i, r in enumerate(refusals[:8]))
                more = f'; ... {len(refusals) - 8} more' if len(refusals) > 8 else ''
                raise _Stop(f'{FAILURE_MOVE_REFUSED}: {len(refusals)} views refused: {shown}{more}')
            res.steps += 1
            observe()
    except _Stop as stop:
        res.grasp_found = False
        res.failure = stop.reason
        emit('failed', reason=stop.reason)

    res.success = False
    if res.grasp_found:
        emit('grasp_found', quality=float(res.grasp.quality))
        if params.execute_grasp:
            emit('execute_grasp')
            try:
                outcome = io.execute_grasp(res.grasp)
                res.grasp_outcome = dict(outcome) if outcome is not None else {}
            except Exception as exc:  # noqa: BLE001 — the approach vector was found; report the execution error
                res.grasp_outcome = {'success': False, 'reason': f'execute grasp failed: {type(exc).__name__}: {exc}'}
            emit('grasp_executed', outcome=to_plain(res.grasp_outcome))
            res.success = bool(res.grasp_outcome.get('success'))
            if not res.success:
                res.failure = f"{FAILURE_EXTRACTION}: {res.grasp_outcome.get('reason') or 'no reason given'}"
        else:
            res.success = None  # found, not executed: extraction not measured
    res.wall_s = clock() - t0
    emit('done', grasp_found=res.grasp_found, success=res.success, steps=res.steps, distance_m=res.distance_m,
         failure=res.failure)
    return res


