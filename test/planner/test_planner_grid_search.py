"""GridSearch baseline: the 5 deg discretization, the documented raster order, wrap-around, exhaustion."""
from __future__ import annotations

import numpy as np
import pytest

from avplug_nodes.core.grid_search import GridSearchPlanner
from avplug_nodes.core.sphere import SCENE_SPHERES, View


def _angles(planner, indices):
    a = planner.grid_angles_deg()
    return [tuple(round(v, 6) for v in a[i]) for i in indices]


@pytest.mark.parametrize('scene,count', [('tabletop', 17 * 37 + 1), ('counter', 7 * 37), ('physical_counter', 7 * 19)])
def test_planner_grid_counts_per_scene(scene, count):
    sphere = SCENE_SPHERES[scene]
    g = GridSearchPlanner(sphere)
    views = g.grid_views()
    assert len(views) == count
    P = np.array([v.p for v in views])
    assert sphere.contains(P).all()
    assert len({tuple(np.round(p, 9)) for p in P}) == count  # no duplicate positions (theta = 0 is one view)
    assert all(v.look_at == (0.0, 0.0, 0.0) for v in views)


def test_planner_grid_raster_order_right_up_left_and_wraps_to_the_bottom():
    sphere = SCENE_SPHERES['counter']  # theta 55..85, phi -90..90
    g = GridSearchPlanner(sphere)
    start = View.from_arrays(sphere.position(70.4, 80.9))  # off-grid: snaps to (70, 80)
    g.reset(start)
    seq = []
    while True:
        plan = g.plan(None, np.zeros((0, 3)), None)
        if plan.status == 'exhausted':
            break
        assert plan.status == 'ok' and len(plan.views) == 1
        seq.append(plan.info['grid_index'])
    phis = list(range(-90, 91, 5))
    expected = [(70, 85), (70, 90)]  # right to the phi bound
    expected += [(65, p) for p in reversed(phis)]  # up one row (smaller theta), back left
    expected += [(60, p) for p in phis]  # up, right
    expected += [(55, p) for p in reversed(phis)]  # the top row, left
    expected += [(85, p) for p in phis]  # no row above: continue at the bottom row, right
    expected += [(80, p) for p in reversed(phis)]
    expected += [(75, p) for p in phis]
    expected += [(70, p) for p in reversed(phis) if p < 80]  # the rest of the start row
    assert _angles(g, seq) == [(float(a), float(b)) for a, b in expected]
    assert len(seq) == len(g.grid_views()) - 1  # every view once; the start counts as visited
    assert g.plan(None, np.zeros((0, 3)), None).status == 'exhausted'


def test_planner_grid_tabletop_passes_the_single_top_view():
    sphere = SCENE_SPHERES['tabletop']
    g = GridSearchPlanner(sphere)
    order = g.raster_order(g.nearest_index(View.from_arrays(sphere.position(5, 90))))
    ang = _angles(g, order)
    assert ang[0] == (5.0, 90.0)
    assert ang[1] == (0.0, 0.0)  # up from the theta = 5 row is the single top view
    assert ang[2] == (85.0, -90.0)  # then the bottom row from the left end, going right
    assert ang[3] == (85.0, -85.0)
    assert sorted(order) == list(range(len(g.grid_views())))


def test_planner_grid_reset_starts_a_new_episode():
    sphere = SCENE_SPHERES['physical_counter']
    g = GridSearchPlanner(sphere)
    v0 = View.from_arrays(sphere.position(60, 0))
    g.reset(v0)
    first = [g.plan(None, None, None).info['grid_index'] for _ in range(3)]
    g.reset(v0)
    again = [g.plan(None, None, None).info['grid_index'] for _ in range(3)]
    assert first == again
    assert _angles(g, first) == [(60.0, 5.0), (60.0, 10.0), (60.0, 15.0)]
    # without reset the first plan takes the current view as the initial one
    g2 = GridSearchPlanner(sphere)
    assert _angles(g2, [g2.plan(None, None, v0).info['grid_index']]) == [(60.0, 5.0)]
    with pytest.raises(ValueError):
        GridSearchPlanner(sphere, step_deg=0.0)
