"""The ROS-free episode loop, driven by a scripted fake EpisodeIO."""
from __future__ import annotations

import json

import numpy as np
import pytest

from avplug_nodes.core.episode import (EpisodeIO, ExecutiveParams, MoveOutcome, Observation, choose_resolution,
                                       grasp_is_success, plan_time_ms, run_episode)
from avplug_nodes.core.sphere import SCENE_SPHERES, View, geodesic_distance
from avplug_nodes.core.types import GraspPlanResult, SuctionGrasp, ViewPlan

SPHERE = SCENE_SPHERES['tabletop']


def view_at(theta_deg: float, phi_deg: float) -> View:
    return View.from_arrays(SPHERE.position(theta_deg, phi_deg))


def ok_grasp(quality: float = 0.9, collision_free: bool = True) -> GraspPlanResult:
    g = SuctionGrasp(np.array([0.01, 0.02, 0.03]), np.array([0.0, 0.0, -1.0]), quality, collision_free)
    return GraspPlanResult('ok', best=g, num_candidates=5)


def no_grasp() -> GraspPlanResult:
    return GraspPlanResult('no_grasp', best=SuctionGrasp(np.zeros(3), np.array([0, 0, -1.0]), 0.3),
                           rejections={'quality': 4})


class FakeIO:
    """Scripted world: the grasp answer after each observation, the plans and move answers, in order.

    grasp_after_obs[i] answers plan_grasp after the i-th observation (0 = initial); plans / moves are consumed in
    order; an Exception instance in any script is raised instead of returned.
    """

    def __init__(self, grasp_after_obs, plans=None, moves=None, start=view_at(40.0, 0.0),
                 exec_outcome=None, visible=True):
        self.grasp_after_obs = list(grasp_after_obs)
        self.plans = list(plans or [])
        self.moves = list(moves or [])
        self.current = start
        self.n_obs = 0
        self.visible = visible
        self.resolutions: list[float] = []
        self.calls: list[str] = []
        self.exec_outcome = exec_outcome if exec_outcome is not None else {'success': True, 'reason': '',
                                                                          'disturbed': []}

    @staticmethod
    def _maybe_raise(item):
        if isinstance(item, BaseException):
            raise item
        return item

    def observe(self) -> Observation:
        self.calls.append('observe')
        self.n_obs += 1
        return Observation(stamp_ns=1000 * self.n_obs, view=self.current, target_visible=self.visible,
                           num_target_points=3 if self.visible else 0)

    def set_map_resolution(self, resolution_m: float) -> None:
        self.calls.append('set_map_resolution')
        self.resolutions.append(resolution_m)

    def plan_grasp(self) -> GraspPlanResult:
        self.calls.append('plan_grasp')
        return self._maybe_raise(self.grasp_after_obs[self.n_obs - 1])

    def plan_view(self) -> ViewPlan:
        self.calls.append('plan_view')
        return self._maybe_raise(self.plans.pop(0))

    def reset_map(self) -> None:
        self.calls.append('reset_map')

    def move_to(self, view: View) -> MoveOutcome:
        self.calls.append('move_to')
        out = self._maybe_raise(self.moves.pop(0)) if self.moves else MoveOutcome(True)
        if out.ok:
            self.current = view
        return out

    def execute_grasp(self, grasp: SuctionGrasp) -> dict:
        self.calls.append('execute_grasp')
        return self._maybe_raise(self.exec_outcome)


def ok_plan(*views: View, total_ms: float = 12.5) -> ViewPlan:
    return ViewPlan('ok', views=list(views), gains=np.linspace(1, 0.5, len(views)), timings_ms={'total': total_ms})


def test_fake_io_satisfies_protocol():
    assert isinstance(FakeIO([ok_grasp()]), EpisodeIO)


def test_success_at_initial_view_is_step_zero():
    io = FakeIO([ok_grasp()])
    res = run_episode(io, SPHERE)
    assert res.success and res.failure is None
    assert res.steps == 0 and res.distance_m == 0.0 and res.plan_ms == []
    assert io.calls == ['observe', 'set_map_resolution', 'plan_grasp', 'execute_grasp']
    assert res.grasp.quality == pytest.approx(0.9)
    assert res.grasp_outcome['success'] is True
    assert res.views == [io.current] and res.stamps_ns == [1000]


def test_success_after_k_steps_counts_steps_distance_and_plan_times():
    targets = [view_at(40.0, 30.0), view_at(60.0, 60.0), view_at(20.0, -45.0)]
    io = FakeIO([no_grasp(), no_grasp(), no_grasp(), ok_grasp()],
                plans=[ok_plan(targets[0], total_ms=10.0), ok_plan(targets[1], total_ms=20.0),
                       ok_plan(targets[2], total_ms=40.0)])
    start = io.current
    res = run_episode(io, SPHERE, ExecutiveParams(execute_grasp=False))
    assert res.grasp_found and res.success is None and res.steps == 3  # found; extraction not measured
    path = [start, *targets]
    expected = sum(float(geodesic_distance(a.p, b.p, SPHERE.radius_m)) for a, b in zip(path, path[1:]))
    assert res.distance_m == pytest.approx(expected)
    assert res.views == path
    assert res.plan_ms == [10.0, 20.0, 40.0] and res.plan_ms_median == 20.0
    assert 'execute_grasp' not in io.calls and res.grasp_outcome is None
    d = res.to_dict()
    json.dumps(d)  # JSON-ready
    assert d['steps'] == 3 and d['grasp_found'] is True and d['success'] is None and len(d['views']) == 4


def test_grasp_status_ok_below_threshold_or_colliding_is_not_success():
    assert not grasp_is_success(ok_grasp(quality=0.5))
    assert not grasp_is_success(ok_grasp(collision_free=False))
    assert grasp_is_success(ok_grasp())
    io = FakeIO([ok_grasp(collision_free=False), ok_grasp()], plans=[ok_plan(view_at(30.0, 10.0))])
    res = run_episode(io, SPHERE)
    assert res.success and res.steps == 1
    assert any(e['event'] == 'grasp_inconsistent' for e in res.events)


def test_zero_gain_triggers_one_map_reset_then_continues():
    v = view_at(50.0, 20.0)
    io = FakeIO([no_grasp(), ok_grasp()], plans=[ViewPlan('zero_gain', timings_ms={'total': 5.0}), ok_plan(v)])
    res = run_episode(io, SPHERE)
    assert res.success and res.steps == 1 and res.recoveries == 1
    assert io.calls[:6] == ['observe', 'set_map_resolution', 'plan_grasp', 'plan_view', 'reset_map', 'plan_view']
    assert res.plan_ms == [5.0, 12.5]  # the recovery re-plan is a planning call too


def test_zero_gain_twice_fails_no_view_left():
    io = FakeIO([no_grasp()], plans=[ViewPlan('zero_gain'), ViewPlan('zero_gain')])
    res = run_episode(io, SPHERE)
    assert not res.success and res.failure.startswith('no view left')
    assert res.recoveries == 1 and io.calls.count('reset_map') == 1 and len(res.plan_ms) == 2


def test_exhausted_plan_fails_no_view_left():
    io = FakeIO([no_grasp()], plans=[ViewPlan('exhausted')])
    res = run_episode(io, SPHERE)
    assert not res.success and res.failure.startswith('no view left') and "'exhausted'" in res.failure
    assert res.steps == 0 and res.events[-1]['event'] == 'done'


def test_refused_move_tries_the_next_ranked_view():
    a, b = view_at(30.0, 10.0), view_at(35.0, 50.0)
    io = FakeIO([no_grasp(), ok_grasp()], plans=[ok_plan(a, b)],
                moves=[MoveOutcome(False, 'unreachable'), MoveOutcome(True)])
    res = run_episode(io, SPHERE)
    assert res.success and res.steps == 1 and res.views[-1] == b
    assert [e['reason'] for e in res.events if e['event'] == 'move_refused'] == ['unreachable']


def test_all_moves_refused_fails_with_the_reasons():
    a, b, c = view_at(30.0, 10.0), view_at(35.0, 50.0), view_at(45.0, 70.0)
    io = FakeIO([no_grasp()], plans=[ok_plan(a, b, c)],
                moves=[MoveOutcome(False, 'unreachable'), MoveOutcome(False, 'collision')])
    res = run_episode(io, SPHERE, ExecutiveParams(max_move_attempts=2, refusal_replans=0))
    assert not res.success
    assert res.failure == 'move refused: 2 views refused: view 0 (unreachable); view 1 (collision)'
    assert io.calls.count('move_to') == 2 and res.steps == 0 and res.distance_m == 0.0 and res.refusals == 2


class RefusalAwareIO(FakeIO):
    """FakeIO whose planner side hears of refused views (as the in-process benchmark's does)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.refused: list[View] = []

    def note_refused(self, view: View) -> None:
        self.calls.append('note_refused')
        self.refused.append(view)


def test_a_wholly_refused_plan_is_planned_again_and_refusals_are_not_steps():
    """Issue 12: the Fetch arm cannot reach the two best views; the loop tells the planner, plans again, and moves
    to the next reachable view. Neither refused view is a step or adds distance."""
    a, b, c = view_at(30.0, 10.0), view_at(35.0, 50.0), view_at(45.0, -20.0)
    io = RefusalAwareIO([no_grasp(), ok_grasp()], plans=[ok_plan(a, b), ok_plan(c)],
                        moves=[MoveOutcome(False, 'unreachable'), MoveOutcome(False, 'joint limit'),
                               MoveOutcome(True)])
    res = run_episode(io, SPHERE, ExecutiveParams(max_move_attempts=2))
    assert res.success and res.steps == 1 and res.views == [view_at(40.0, 0.0), c]
    assert res.refusals == 2 and io.refused == [a, b]
    assert res.distance_m == pytest.approx(float(geodesic_distance(view_at(40.0, 0.0).p, c.p, SPHERE.radius_m)))
    assert [e['event'] for e in res.events].count('replan_after_refusals') == 1
    assert len(res.plan_ms) == 2  # the re-plan is a planning call, not a step
    assert res.to_dict()['refusals'] == 2


def test_a_replan_after_refusals_that_gains_nothing_resets_the_map_and_goes_on():
    """With the refused views left out, nothing may gain: the re-plan gets the seed's recovery (reset the map, plan
    again) instead of ending the episode as 'move refused' (seen: counter tier 3, realistic sensing, Fetch arm)."""
    a, c = view_at(30.0, 10.0), view_at(45.0, -20.0)
    io = RefusalAwareIO([no_grasp(), ok_grasp()], plans=[ok_plan(a), ViewPlan('zero_gain'), ok_plan(c)],
                        moves=[MoveOutcome(False, 'unreachable'), MoveOutcome(True)])
    res = run_episode(io, SPHERE)
    assert res.success and res.steps == 1 and res.views[-1] == c
    assert res.refusals == 1 and res.recoveries == 1 and io.refused == [a]
    assert io.calls.count('reset_map') == 1 and len(res.plan_ms) == 3


def test_refusal_replans_are_bounded():
    a = view_at(30.0, 10.0)
    io = RefusalAwareIO([no_grasp()], plans=[ok_plan(a)] * 3, moves=[MoveOutcome(False, 'unreachable')] * 3)
    res = run_episode(io, SPHERE, ExecutiveParams(max_move_attempts=2, refusal_replans=2))
    assert not res.success and res.failure.startswith('move refused: 3 views refused')
    assert io.calls.count('plan_view') == 3 and res.steps == 0 and res.refusals == 3


def test_step_limit():
    h = 3
    views = [view_at(20.0 + 10 * i, 10.0 * i) for i in range(h + 2)]
    io = FakeIO([no_grasp()] * (h + 2), plans=[ok_plan(v) for v in views])
    res = run_episode(io, SPHERE, ExecutiveParams(max_steps=h))
    assert not res.success and res.failure == 'step limit 3 reached'
    assert res.steps == h and io.calls.count('move_to') == h and io.calls.count('plan_grasp') == h + 1


def test_max_steps_zero_only_checks_the_initial_view():
    res = run_episode(FakeIO([no_grasp()]), SPHERE, ExecutiveParams(max_steps=0))
    assert res.failure == 'step limit 0 reached' and res.steps == 0


@pytest.mark.parametrize('stage, expected', [
    ('grasp', 'plan grasp timed out: no answer from /avplug/grasp/plan within 5 s'),
    ('plan', 'plan view failed: RuntimeError: planner crashed'),
    ('move', 'move timed out'),
])
def test_io_exceptions_become_precise_failures(stage, expected):
    grasps = [TimeoutError('no answer from /avplug/grasp/plan within 5 s')] if stage == 'grasp' else [no_grasp()]
    plans = [RuntimeError('planner crashed')] if stage == 'plan' else [ok_plan(view_at(30.0, 0.0))]
    moves = [TimeoutError()] if stage == 'move' else []
    io = FakeIO(grasps, plans=plans, moves=moves)
    res = run_episode(io, SPHERE)
    assert not res.success and res.failure == expected
    assert res.events[-2]['event'] == 'failed' and res.events[-1]['event'] == 'done'


def test_success_means_the_target_came_out():
    io = FakeIO([ok_grasp()], exec_outcome={'success': False, 'reason': 'disturbed: cfl_1', 'disturbed': ['cfl_1']})
    res = run_episode(io, SPHERE)
    assert res.grasp_found and res.success is False and res.failure == 'extraction failed: disturbed: cfl_1'
    ok = run_episode(FakeIO([ok_grasp()]), SPHERE)
    assert ok.grasp_found and ok.success is True and ok.failure is None


def test_execute_grasp_exception_is_reported_in_outcome():
    io = FakeIO([ok_grasp()], exec_outcome=RuntimeError('suction lost'))
    res = run_episode(io, SPHERE)
    assert res.grasp_found and not res.success  # the approach vector was found (the seed's metric), not extracted
    assert res.grasp_outcome == {'success': False, 'reason': 'execute grasp failed: RuntimeError: suction lost'}
    assert res.failure == 'extraction failed: execute grasp failed: RuntimeError: suction lost'


def test_time_limit_uses_injected_clock():
    t = [0.0]

    def clock():
        t[0] += 1.0
        return t[0]

    views = [view_at(20.0 + i, 0.0) for i in range(50)]
    io = FakeIO([no_grasp()] * 51, plans=[ok_plan(v) for v in views])
    res = run_episode(io, SPHERE, ExecutiveParams(episode_time_limit_s=20.0), clock=clock)
    assert not res.success and res.failure == 'episode time limit 20 s reached'


def test_events_reach_the_observer_and_a_broken_observer_is_ignored():
    seen = []

    def observer(ev):
        seen.append(ev['event'])
        raise ValueError('observer bug')

    res = run_episode(FakeIO([no_grasp(), ok_grasp()], plans=[ok_plan(view_at(30.0, 0.0))]), SPHERE,
                      on_event=observer)
    assert res.success
    assert seen == [e['event'] for e in res.events]
    assert seen[0] == 'start' and seen[-1] == 'done' and 'move' in seen and 'execute_grasp' in seen


def test_plan_time_falls_back_to_wall_time():
    assert plan_time_ms(ViewPlan('ok', timings_ms={'total': 3.0}), 99.0) == 3.0
    assert plan_time_ms(ViewPlan('ok', timings_ms={'raycast': 3.0}), 99.0) == 99.0
    assert plan_time_ms(ViewPlan('ok', timings_ms={'total': float('nan')}), 7.0) == 7.0


def test_bad_parameters_raise_naming_the_field():
    with pytest.raises(ValueError, match='max_steps'):
        ExecutiveParams(max_steps=-1)
    with pytest.raises(ValueError, match='max_move_attempts'):
        ExecutiveParams(max_move_attempts=0)
    with pytest.raises(ValueError, match='resolution_rule'):
        ExecutiveParams(resolution_rule='coarse')


def test_choose_resolution_follows_the_seed():
    p = ExecutiveParams()
    assert choose_resolution(False, p) == pytest.approx(0.01)
    assert choose_resolution(True, p) == pytest.approx(0.03)
    assert choose_resolution(True, ExecutiveParams(resolution_partial_m=0.02)) == pytest.approx(0.02)


@pytest.mark.parametrize('visible, expected', [(True, 0.03), (False, 0.01)])
def test_the_loop_applies_the_seed_resolution_rule_once_after_the_first_observation(visible, expected):
    io = FakeIO([no_grasp(), ok_grasp()], plans=[ok_plan(view_at(30.0, 0.0))], visible=visible)
    res = run_episode(io, SPHERE)
    assert io.resolutions == [expected] and res.resolution_m == expected
    assert io.calls[:3] == ['observe', 'set_map_resolution', 'plan_grasp']
    assert res.target_initially_visible is visible and res.to_dict()['resolution_m'] == expected


def test_a_fixed_resolution_rule_leaves_the_map_alone():
    io = FakeIO([ok_grasp()])
    res = run_episode(io, SPHERE, ExecutiveParams(resolution_rule='fixed'))
    assert io.resolutions == [] and res.resolution_m is None and 'set_map_resolution' not in io.calls


def test_an_interrupted_episode_says_where_it_stopped_and_keeps_its_counts():
    views = [view_at(30.0, 10.0 * i) for i in range(5)]
    io = FakeIO([no_grasp()] * 5, plans=[ok_plan(v) for v in views])
    moves = []
    stop = {'why': None}
    real_move = io.move_to

    def move_then_stop(view):
        out = real_move(view)
        moves.append(view)
        if len(moves) == 2:
            stop['why'] = 'SIGTERM'
        return out

    io.move_to = move_then_stop
    res = run_episode(io, SPHERE, interrupted=lambda: stop['why'])
    assert not res.success and res.failure == 'interrupted by SIGTERM during observe'
    assert res.steps == 2 and len(res.views) == 2  # the second move happened; its observation was never made


def test_an_io_failure_caused_by_the_stop_is_reported_as_the_stop():
    stop = {'why': None}

    def failing_plan():
        stop['why'] = 'SIGINT'
        raise RuntimeError('failed to create timer: the given context is not valid')

    io = FakeIO([no_grasp()])
    io.plan_view = failing_plan
    res = run_episode(io, SPHERE, interrupted=lambda: stop['why'])
    assert res.failure == 'interrupted by SIGINT during plan view'
