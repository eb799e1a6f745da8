"""The baselines AVPLUG is compared with, besides GridSearch (ROS-free, the same ``plan()`` interface).

* ``RandomViewPlanner`` (``policy='random'``): each plan draws views uniformly by area on the scene's part of V
  (``ViewSphere.sample_positions``), every one looking at the worksurface centre (as GridSearch's views do), and
  drops those within ``baseline_revisit_angle_deg`` of a view already visited (no revisits). It answers
  ``num_random_views`` of them, in draw order (a refused move takes the next). It ignores the map and the target.
* ``NbvPlanner`` (``policy='nbv'``): the classic volumetric next-best view users would pick instead, with no target
  prior. Candidate views: ``nbv_positions`` points spread uniformly by area over the allowed patch of V (a Fibonacci
  lattice, as AVPLUG's), each looking at the worksurface centre and at four points ``nbv_look_at_offset_m`` away
  along x and y. Gain of a view: ``nbv_rays`` rays uniform by solid angle in the same field-of-view cone as AVPLUG's
  (``AvplugParams.fov_cone_half_angle_deg``) cast through the **3-D map** up to ``nbv_max_range_m`` or the first
  occupied voxel; a ray's value is the expected number of unknown voxels it would observe when each unknown voxel is
  empty with probability 0.5 and free voxels are transparent — the occlusion-aware volumetric information of Isler
  et al. 2016, as compared by Delmerico et al. 2018 ("A comparison of volumetric information gain metrics for active
  3D object reconstruction") — i.e. sum_{i<k} 0.5^i = 2 (1 - 0.5^k) for the k unknown voxels the ray crosses before
  an occupied one; the view's gain is the mean over its rays / 2, in [0, 1]. Objective: the same as AVPLUG's (3.1):
  ``alpha * gain - (1 - alpha) * L / (pi r)`` with AVPLUG's ``alpha`` and the geodesic distance L from the current
  camera position. Views within ``baseline_revisit_angle_deg`` of a visited one are dropped; no candidate with positive
  gain -> ``'zero_gain'`` (the episode loop resets the map, as for AVPLUG).

Frames: world, metres; views look at points on the worksurface (z = 0).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Optional

import numpy as np

from avplug_nodes.core.params import check_fields, param
from avplug_nodes.core.sphere import REFUSED_VIEW_ANGLE_DEG, View, ViewSphere, VisitedViews
from avplug_nodes.core.types import ViewPlan
from avplug_nodes.core.view_planner import AvplugParams, cone_rays, fibonacci_cone_directions, fibonacci_patch_points


@dataclass(frozen=True)
class BaselineParams:
    """Parameters of the Random and NBV baselines (angles in degrees, lengths in metres)."""

    num_random_views: int = param(16, 'random: views answered per plan, in draw order', low=1)
    nbv_positions: int = param(128, 'nbv: candidate camera positions on V (Fibonacci lattice)', low=1)
    nbv_look_at_offset_m: float = param(0.1, 'nbv: look-at points at the worksurface centre and this far along x '
                                             'and y (m)', low=0.0, high=0.2)
    nbv_rays: int = param(64, 'nbv: rays per candidate view in the FOV cone', low=1)
    nbv_max_range_m: float = param(1.5, 'nbv: ray length (m)', low=0.0, low_open=True)
    baseline_revisit_angle_deg: float = param(5.0, 'random/nbv: no candidate this close (position and axis) to a '
                                                   "visited view (deg; GridSearch's lattice step)", low=0.0,
                                              high=180.0, high_open=True)
    nbv_max_ranked_views: int = param(64, 'nbv: views answered per plan, best first', low=1)

    def __post_init__(self) -> None:
        check_fields(self)


class _VisitBookkeeping:
    """The baselines' shared memory of views: visited ones are not revisited, refused ones (the arm could not get
    there) are never offered again this episode."""

    def _init_visits(self, params: BaselineParams) -> None:
        self._visited = VisitedViews(params.baseline_revisit_angle_deg)
        self._refused = VisitedViews(max(params.baseline_revisit_angle_deg, REFUSED_VIEW_ANGLE_DEG))

    def reset(self, initial_view: View) -> None:
        self._visited.clear()
        self._visited.add(initial_view)
        self._refused.clear()

    def note_refused(self, view: View) -> None:
        """The arm could not reach ``view``: never offer it (or one this close) again this episode."""
        self._refused.add(view)

    def _unavailable(self, positions: np.ndarray, look_at: np.ndarray) -> np.ndarray:
        """N bool: visited (no revisits) or near a view the arm refused."""
        return self._visited.mask(positions, look_at) | self._refused.mask(positions, look_at)


class RandomViewPlanner(_VisitBookkeeping):
    """Uniform random views on V, no revisits (module docstring)."""

    uses_map = False

    def __init__(self, sphere: ViewSphere, params: BaselineParams = BaselineParams()):
        self.sphere = sphere
        self.params = params
        self._init_visits(params)

    def plan(self, occ_map, target_points_world: np.ndarray, current_view: Optional[View],
             rng: np.random.Generator) -> ViewPlan:
        t0 = time.perf_counter()
        self._visited.add(current_view)
        want = self.params.num_random_views
        views: list[View] = []
        for _ in range(64):  # a patch nearly covered by visits may need many draws
            P = self.sphere.sample_positions(rng, 4 * want)
            C = np.zeros_like(P)
            keep = ~self._unavailable(P, C)
            views += [View.from_arrays(p, (0.0, 0.0, 0.0)) for p in P[keep]]
            if len(views) >= want:
                break
        views = views[:want]
        ms = 1e3 * (time.perf_counter() - t0)
        if not views:
            return ViewPlan('exhausted', [], np.zeros(0), np.zeros(0), {'total': ms}, {'visited': len(self._visited)})
        return ViewPlan('ok', views, np.zeros(len(views)), np.zeros(len(views)), {'total': ms},
                        {'visited': len(self._visited)})


class NbvPlanner(_VisitBookkeeping):
    """Volumetric next-best view on the 3-D map (module docstring)."""

    uses_map = True

    def __init__(self, sphere: ViewSphere, avplug_params: AvplugParams = AvplugParams(),
                 params: BaselineParams = BaselineParams()):
        self.sphere = sphere
        self.alpha = float(avplug_params.alpha)
        self.params = params
        pos = fibonacci_patch_points(sphere, params.nbv_positions)
        d = params.nbv_look_at_offset_m
        looks = np.array([[0.0, 0.0, 0.0], [d, 0.0, 0.0], [-d, 0.0, 0.0], [0.0, d, 0.0], [0.0, -d, 0.0]])
        if d == 0.0:
            looks = looks[:1]
        self.positions = np.repeat(pos, len(looks), axis=0)
        self.look_at = np.tile(looks, (len(pos), 1))
        self.cone = fibonacci_cone_directions(avplug_params.fov_cone_half_angle_deg, params.nbv_rays)
        self._init_visits(params)

    def gains(self, occ_map, positions: np.ndarray, look_at: np.ndarray) -> np.ndarray:
        """Occlusion-aware volumetric gain in [0, 1] of each view (module docstring); one raycast call."""
        n = len(positions)
        if n == 0:
            return np.zeros(0)
        dirs = cone_rays(positions, look_at, self.cone)
        k = len(self.cone)
        res = occ_map.raycast(np.repeat(positions, k, axis=0), dirs.reshape(-1, 3), self.params.nbv_max_range_m)
        unknown = np.asarray(res.unknown_count, dtype=np.float64).reshape(n, k)
        return (1.0 - 0.5 ** unknown).mean(axis=1)  # 2 (1 - 0.5^k) per ray, / 2

    def plan(self, occ_map, target_points_world: np.ndarray, current_view: Optional[View],
             rng: np.random.Generator) -> ViewPlan:
        t0 = time.perf_counter()
        self._visited.add(current_view)
        fresh = ~self._unavailable(self.positions, self.look_at)
        P, C = self.positions[fresh], self.look_at[fresh]
        g = self.gains(occ_map, P, C)
        t_gain = time.perf_counter()
        scores = self.alpha * g
        if current_view is not None and len(P):
            scores = scores - (1.0 - self.alpha) * self.sphere.geodesic(current_view.p[None, :], P) / (
                np.pi * self.sphere.radius_m)
        useful = np.nonzero(g > 0.0)[0]
        order = useful[np.lexsort((-g[useful], -scores[useful]))][: self.params.nbv_max_ranked_views]
        timings = {'gain': 1e3 * (t_gain - t0), 'total': 1e3 * (time.perf_counter() - t0)}
        info = {'num_candidate_views': int(len(P)), 'candidate_positions': P, 'candidate_look_at': C,
                'candidate_gains': g}
        if len(order) == 0:
            self._visited.clear(keep_last=current_view is not None)  # the loop resets the map: visits start over
            return ViewPlan('zero_gain', [], np.zeros(0), np.zeros(0), timings, info)
        return ViewPlan('ok', [View.from_arrays(P[i], C[i]) for i in order], g[order], scores[order], timings, info)
