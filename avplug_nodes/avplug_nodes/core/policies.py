"""The view policies behind one ``plan()`` interface (ROS-free): AVPLUG and the baselines it is compared with.

Every policy has ``reset(initial_view)``, ``plan(occ_map, target_points_world, current_view, rng) -> ViewPlan``
(``avplug_nodes.core.types.ViewPlan``) and ``uses_map`` (whether it reads the occupancy map). ``make_view_planner``
builds the one a name asks for; the ``view_planner`` node (``policy:=...``), the in-process benchmark and the bag
replay all call it, so they run the same policy code.

* ``avplug``: ``view_planner.AvplugPlanner`` (the seed's algorithm); needs the target's mesh, and takes the grasp
  planner's ``SuctionGraspParams`` (its graspability gain judges the seen surface with the grasp planner's tests,
  for the sensor the grasp planner is configured for).
* ``gridsearch``: ``grid_search.GridSearchPlanner`` (the seed's baseline, a 5 deg raster).
* ``random``: ``baselines.RandomViewPlanner`` (uniform on V, no revisits).
* ``nbv``: ``baselines.NbvPlanner`` (volumetric next-best view on the 3-D map, no target prior).
"""
from __future__ import annotations

from typing import Optional

import trimesh

from avplug_nodes.core.baselines import BaselineParams
from avplug_nodes.core.sphere import ViewSphere
from avplug_nodes.core.suction_grasp import SuctionGraspParams
from avplug_nodes.core.view_planner import AvplugParams

POLICIES = ('avplug', 'gridsearch', 'random', 'nbv')


def make_view_planner(policy: str, sphere: ViewSphere, target_mesh: Optional[trimesh.Trimesh] = None,
                      avplug_params: AvplugParams = AvplugParams(), grid_step_deg: float = 5.0,
                      baseline_params: BaselineParams = BaselineParams(),
                      grasp_params: SuctionGraspParams = SuctionGraspParams()):
    """The planner of ``policy`` on the view sphere ``sphere`` (module docstring); ``grasp_params``: the grasp
    planner's settings (AVPLUG's graspability gain only)."""
    if policy == 'avplug':
        from avplug_nodes.core.view_planner import AvplugPlanner

        if target_mesh is None:
            raise ValueError('policy avplug needs the target mesh')
        return AvplugPlanner(sphere, target_mesh, avplug_params, grasp_params)
    if policy == 'gridsearch':
        from avplug_nodes.core.grid_search import GridSearchPlanner

        return GridSearchPlanner(sphere, grid_step_deg)
    if policy == 'random':
        from avplug_nodes.core.baselines import RandomViewPlanner

        return RandomViewPlanner(sphere, baseline_params)
    if policy == 'nbv':
        from avplug_nodes.core.baselines import NbvPlanner

        return NbvPlanner(sphere, avplug_params, baseline_params)
    raise ValueError(f'policy must be one of {", ".join(POLICIES)}, got {policy!r}')
