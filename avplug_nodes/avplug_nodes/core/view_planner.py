"""AVPLUG: approach-vector planning for unicontact grasping (seed §3.1 "Surrogate Objective", §3.2, §4 "Recovery Mode").

One ``plan`` call, on the occupancy map M of the current episode (states -1 unknown, 0 free, 1 occupied):

1. **Candidate target locations U** on the support-plane slice of M (the voxel layer containing z = 0), unknown cells
   on the worksurface only (|x|, |y| <= 0.2 m: the target rests on it, and look-at points must lie on it).
   * partially occluded (target points visible): unknown cells whose horizontal (xy) distance to a visible target
     point is below ``partial_distance_threshold_m``; U is drawn uniformly from them. The distance is horizontal
     because U lives on the plane while the visible points are on the bulb's surface up to ~0.11 m above it.
     When no unknown cell is that close (the target's surroundings are all known), the fully-occluded distribution
     is used instead (``info['fallback']``). With ``remember_target_points`` (default) the planner keeps the target
     points seen since ``reset`` and uses them when the current frame shows none (``info['case'] =
     'partial_remembered'``): the target does not move, and once seen, its own lower surface is occupied in the
     support-plane slice, so the fully-occluded Minkowski sum would rule out exactly where it is.
   * fully occluded: for every stable pose (``target_footprints``) x 8 z-rotations, the positions where the target's
     footprint would overlap the known region are the Minkowski sum known (+) -footprint, computed exactly on the grid
     as a binary dilation (cv2.dilate with the footprint as kernel). The known region is the occupied cells (their
     self-intersecting contours smoothed by dilation + erosion, as in the seed), the free cells, and the cells off the
     worksurface. The remaining unknown positions, summed over poses x rotations with weight = pose probability / 8
     and normalized, form the location distribution; U is sampled from it without replacement.
2. **Outward rays**: from each u in U, rays towards ``num_outward_directions`` points spread uniformly by area over
   the allowed patch of V (precomputed: a Fibonacci lattice in (cos theta, phi)); each ray therefore meets V inside
   the scene's theta/phi limits at p. The ray starts where it leaves the support-plane voxel layer (half a voxel above
   the plane: the plane's own occupied cells must not block it) and ends at p. A ray meeting no occupied voxel is a
   clear line of sight and gives the candidate vector v = (p, -d), i.e. ``View(p, c=u)``. All rays: one raycast call.
3. **Information gain Delta I(v)**: ``num_cone_rays`` rays uniform by solid angle in the FOV cone (half-angle
   ``fov_cone_half_angle_deg``) around -d from p (precomputed Fibonacci cap), intersected with the support plane.
   Delta I = (distinct unknown cells reached) / (distinct cells reached), cells on the worksurface only, 0 when none.
   Occlusion-aware (default): each ray is cast to half a voxel above the plane and one stopped by an occupied voxel
   reaches nothing (stricter than the seed's text: a camera cannot see the plane through an object). With
   ``occlusion_aware_gain=False`` the seed's plain version: every ray reaches its plane intersection.
   All cone rays of all candidates: one raycast call.
4. **Objective (3.1)**: score = alpha * Delta I - (1 - alpha) * L(v_{t-1}, v) / (pi r), L the geodesic distance on V
   (metres) between the current and the candidate camera positions, normalized by the longest geodesic pi r so both
   terms lie in [0, 1]. Default alpha = 0.8: a view half a sphere away must offer 0.25 more unknown fraction than a
   view at the current position, so gain dominates (the seed's AVPLUG travels 2-3x further than GridSearch) while
   near-equal gains — the seed's stated reason for the term — are resolved towards the nearer view. Only views with
   Delta I > 0 are ranked (alpha -> 0 then picks the nearest *useful* view; step 8 adds G and the views with G > 0).
5. **Recovery**: no candidate with positive gain (or no U / no clear ray) -> ``ViewPlan('zero_gain')``; the caller
   resets the map and plans again (seed §4 "Recovery Mode"); the caller enforces H.
6. **Target views and no revisits (addition to the seed, for its Fig. 4.3 failure mode)**. The seed's steps 1-5
   aim every candidate at *unknown cells*; once the target is seen but not graspable and its surroundings are known,
   the partial case's few remaining cells keep yielding the same high-gain view from which the target is not graspable
   (or not even visible), zero gain follows, the map is reset and the same view is chosen again, until H = 212.
   Three additions break that loop, all parameters:
   * ``target_views`` (default on): whenever target points are known (the frame's, or the remembered ones) — the
     planner is only asked when no grasp cleared the threshold — candidate views whose optical axis passes through a
     target point are added: outward rays from ``num_target_view_points`` target points (drawn with ``rng``) to the
     same patch points of V, starting ``1.75 * resolution`` out of the point's own voxel, clear when they meet no
     occupied voxel; v = (p, c) with c where the line p -> t meets the support plane (kept only when c is on the
     worksurface). They are scored with the same objective; their Delta I counts only the target's neighbourhood
     (cells within ``partial_distance_threshold_m`` of a target point, xy). When no candidate at all has positive
     gain but untried target views exist, those are ranked by the objective (the nearest untried direction onto
     the target first, ``info['target_views_zero_gain']``) instead of answering ``zero_gain``: with the target in
     hand the missing information is a new direction onto its surface, which no map reset provides.
   * ``min_revisit_angle_deg`` (default 8 deg; 0 disables): a candidate whose camera position (seen from the sphere
     centre) AND optical axis are both within that angle of a view visited since the last recovery (the planner's
     own ``zero_gain`` answer, after which the caller resets the map; the current view stays visited) is not
     proposed. Visited views are the ``current_view`` of every ``plan`` call and the ``reset`` view.
   * ``keep_target_seen_visits`` (default on, since 2026-12-23): a visited view whose frame showed the target (the
     ``target_points_world`` of its ``plan`` call are not empty) stays visited for the whole episode, through the
     recoveries: the target was seen from there without a grasp, and a map reset changes neither. Without it, once
     the target's graspable side lay outside what the planner expected, the views after each reset repeated the
     ones before it until H (5 counter rollouts of the 2026-12-23 Table 4.1 sweep, 7-58 resets each).
     ``release_target_seen_when_stuck`` (default on, since 2026-12-24): when the plan right after a map reset still
     finds no view but those, they are offered again instead of answering ``zero_gain`` a second time, which ends
     the episode ("no view left") with steps left; a second look from there sees another frame (a noisy sensor's
     new draw, a map rebuilt since the reset), and the episode runs on to H at worst.
   ``target_views=False, min_revisit_angle_deg=0`` is the seed's plain behaviour.
7. Resolution is the episode's map choice: ``avplug_nodes.core.episode.choose_resolution`` (seed §4: 1 cm fully
   occluded, 3 cm otherwise).
8. **Graspability gain (ours, switchable: ``graspability_gain``, default on; issue 14)**. Once the target is seen,
   Delta I still only counts unknown space: nothing asks from where the visible target would be graspable (the
   seed's Fig. 4.3: it misses graspable vectors by centimetres and moves away to see more). With the gain, whenever
   target points are known (the frame's or the remembered ones; the planner also keeps them 3 mm-deduplicated with
   each point's camera, ``_remember_fine``), every candidate gets G(v) in [0, 1], the expected graspable target
   area from v (``avplug_nodes.core.graspability``, whose docstring has the details):
   * surface elements: the observed target surface (local normal + the cup ring's planarity and coverage, the grasp
     planner's own tests and thresholds: ``SuctionGraspParams`` psi = 15 deg, 15 mm cup, q >= 0.75; the planner is
     given the grasp planner's settings, and with a noisy sensor's ``depth_noise_*`` model the rings discount the
     noise as the grasp planner's do: ``graspability_noise_model``, default on) and the known
     mesh's unseen surface, placed by registering the mesh to the points (``core.target_registration``, stable
     poses x yaws; redone only when new points do not fit the last pose), weighted by the registration's inlier
     fraction x ``graspability_model_weight`` (halved when ``surface_ambiguous``);
   * element j counts for v when its normal is within psi of v's optical axis, it lies in v's FOV cone and its line
     of sight to p is not blocked (one raycast for all pairs; unknown voxels within the gripper's length of the
     contact count with ``graspability_unknown_prior``);
   * G = A_exp / max(A_pot, A_ref): the expected area over the unblocked potential area, or over A_ref (3 cup areas,
     capped at the model's best single-view graspable area) when that is smaller: G = 1 means "a certainly free
     patch of at least A_ref that the grasp planner would accept".
   The objective becomes score = alpha * (Delta I + lambda G) - (1 - alpha) * L / (pi r), lambda =
   ``graspability_weight`` = 2: Delta I near a seen target is often 1 (the plan bench's best gains), so a
   certainly graspable view (G = 1) must beat any exploring view; with lambda = 2 it does by alpha * 1 = 0.8, four
   times the largest travel difference (1 - alpha = 0.2), while a view whose graspable surface is only expected
   behind unknown space (G = prior = 0.5) ties with a whole unknown fraction; among views that all offer enough
   surface (G = 1 saturates) the travel term picks the nearest. Views with G > 0 are ranked even with Delta I = 0
   (ties: Delta I, then G). Candidates also include **grasp views** (``num_grasp_views`` elements spread by
   farthest-point order, each along its normal and 6 directions ``grasp_view_tilt_deg`` from it; p on V within its
   theta / phi limits, c on the worksurface, the axis through the element; their Delta I is not computed: 0) and,
   with ``grasp_view_off_axis_deg`` > 0, **off-axis grasp views**: the camera that far around each of those axis
   lines, six ways, its axis parallel to the line, so the element sits off the image centre. The grasp needs the
   approach within psi of the optical axis, not the contact on it: under the counter's wall cabinet the views on a
   horizontal normal's line lie below V or in the cabinet, while a camera 20 deg around it, looking parallel, can
   see the contact from the front (``avplug-bench solvable --aims any`` found such views solving counter scenes no
   view on the line solves). The revisit and refused-view rules apply to them as to all. With
   ``graspability_tool_check`` (off by default: fewer steps on the mug, box and bottle in ideal mode, nothing with
   realistic sensing and the Fetch arm; docs/MEASUREMENTS.md, "The tool in G") the line of sight is not the only
   test: the best-ranked view's pairs also get the grasp planner's approach sweep of the whole gripper (cup,
   shaft, camera body, flange) against the map's occupied voxels (``graspability.ToolSweeps``), and a pair it
   blocks drops out of G. Tested G is at most untested G, so this runs lazily: the best view is tested and
   re-scored until the best is a tested one (at most ``tool_check_max_views`` per plan, ``tool_check_max_pairs``
   pairs each). Fully occluded (no target points): G is never computed and the plan is exactly steps 1-7's; with
   the gain off (the seed's AVPLUG), likewise for every case (``test/planner/test_planner_graspability_gain.py``
   holds plans recorded before the gain existed). The gain is on by default since it won on the four targets
   (docs/MEASUREMENTS.md "Four targets and the graspability gain": fewer steps in 22 of 24 configurations, less
   travel in 20, the same extraction).

Frames: world (z up, worksurface z = 0), metres. The map is duck-typed (``avplug_nodes.core.occupancy_map``
interface: ``support_plane_slice()``, ``raycast(origins, directions, max_lengths)``). No ROS imports.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np
import trimesh
from scipy.spatial import cKDTree

from avplug_nodes.core import graspability as grasp_gain
from avplug_nodes.core.occupancy_map import cell_keys
from avplug_nodes.core.params import check_fields, param
from avplug_nodes.core.sphere import REFUSED_VIEW_ANGLE_DEG, View, ViewSphere, VisitedViews
from avplug_nodes.core.suction_grasp import SuctionGraspParams
from avplug_nodes.core.target_footprints import Footprint, compute_footprints, footprint_kernel
from avplug_nodes.core.types import ViewPlan

_GOLDEN = (1.0 + np.sqrt(5.0)) / 2.0
UNKNOWN, FREE, OCCUPIED = -1, 0, 1


def _query_tree(points: np.ndarray) -> cKDTree:
    """A k-d tree for one batch of nearest-point queries: unbalanced, uncompacted nodes build in about half the time
    (the target's ~18,000 points of a near view: 3 ms instead of 6) and the nearest distances are the same."""
    return cKDTree(points, balanced_tree=False, compact_nodes=False)


@dataclass(frozen=True)
class AvplugParams:
    """AVPLUG parameters (angles in degrees, lengths in metres). The map resolution is the episode's choice
    (``avplug_nodes.core.episode.choose_resolution``), not the planner's."""

    alpha: float = param(0.8, 'objective weight of Delta I against the normalized geodesic distance (step 4)',
                         low=0.0, high=1.0)
    num_candidate_locations: int = param(32, '|U|, candidate target locations per plan', low=1)
    num_outward_directions: int = param(96, 'outward rays per location, spread over the allowed patch of V', low=1)
    fov_cone_half_angle_deg: float = param(22.5, 'FOV cone half-angle: half the 45 deg vertical FOV of the 640x480 '
                                                 'Carmine, the inscribed cone (deg)', low=0.0, high=90.0,
                                           low_open=True, high_open=True)
    num_cone_rays: int = param(64, 'rays per candidate view for Delta I', low=1)
    partial_distance_threshold_m: float = param(0.08, 'unknown cells this close (xy) to a visible target point are '
                                                      'candidates (~ the bulb width plus a margin) (m)', low=0.0,
                                                low_open=True)
    occlusion_aware_gain: bool = param(True, 'cone rays stopped by occupied voxels reach nothing (step 3)')
    max_candidate_views: int = param(256, 'clear (u, p) pairs evaluated for gain; a random subset when more', low=1)
    max_ranked_views: int = param(64, 'views returned in the plan, best first', low=1)
    num_rotations: int = param(8, 'z-rotation bins per stable pose (seed)', low=1)
    max_stable_poses: int = param(8, 'most probable stable poses of the target kept', low=1)
    min_pose_probability: float = param(0.01, 'stable poses rarer than this are dropped', low=0.0, high=1.0)
    smoothing_kernel_cells: int = param(3, 'dilation/erosion kernel for self-intersecting occupied contours (cells)',
                                        low=1)
    max_target_points: int = param(5000, 'visible target points kept for the distance query (strided subsample)',
                                   low=1)
    remember_target_points: bool = param(True, "use the episode's earlier target points when the frame shows none")
    target_views: bool = param(True, 'add views whose axis passes through target points (step 6)')
    num_target_view_points: int = param(16, 'target points the target views are aimed at', low=1)
    min_revisit_angle_deg: float = param(8.0, 'no candidate this close (position and axis) to a visited view; 0: off '
                                              '(deg)', low=0.0, high=180.0, high_open=True)
    keep_target_seen_visits: bool = param(True, 'a visited view whose frame showed the target (and no grasp) stays '
                                                'visited for the whole episode, through map resets (step 6)')
    release_target_seen_when_stuck: bool = param(True, 'when a map reset leaves no view but those kept visited for '
                                                       'having shown the target, offer them again rather than end '
                                                       'the episode with steps left (step 6)')
    # step 8: the graspability gain (on by default; off: steps 1-7 exactly, the seed's AVPLUG)
    graspability_gain: bool = param(True, 'step 8: add the expected graspable target area G of each view to the '
                                           'objective, and views aimed along the target surface normals')
    graspability_weight: float = param(2.0, 'lambda: objective weight of G in alpha * (Delta I + lambda G) (step 8)',
                                       low=0.0)
    graspability_unknown_prior: float = param(0.5, 'probability that unknown voxels within the gripper length of a '
                                                   'contact are free (step 8)', low=0.0, high=1.0)
    graspability_model_weight: float = param(1.0, "confidence of the registered model's unseen surface (times the "
                                                  "registration's inlier fraction, halved when surface-ambiguous); "
                                                  "0: the observed surface only, no registration", low=0.0, high=1.0)
    graspability_reference_cups: float = param(3.0, "A_ref in cup areas (pi r^2): G measures the expected area "
                                                    "against it, capped at the model's best single-view graspable "
                                                    "area (step 8)", low=0.0, low_open=True)
    graspability_elements: int = param(600, 'surface elements over the whole model: element spacing '
                                            'sqrt(model area / this) (step 8)', low=1)
    num_grasp_views: int = param(24, 'target surface elements the grasp views are aimed at, 7 directions each '
                                     '(step 8; 0: none)', low=0)
    grasp_view_tilt_deg: float = param(10.0, "tilt of a grasp view's 6 extra directions from the element normal "
                                             "(deg; below the grasp planner's psi)", low=0.0, high=90.0)
    grasp_view_off_axis_deg: float = param(0.0, "also place each grasp view's camera this far around its axis line, "
                                                "six ways, the axis kept parallel (the element off the image centre; "
                                                "step 8; 0: none)", low=0.0, high=60.0)
    max_graspability_rays: int = param(20000, '(view, element) pairs cast for G per plan; an even subset when more '
                                              '(step 8)', low=1)
    graspability_noise_model: bool = param(True, "with a noisy sensor in the grasp planner's settings (its "
                                                 "depth_noise_* model), the seen rings discount its noise as the "
                                                 "grasp planner's do (step 8; off: G tests them as if exact)")
    graspability_tool_check: bool = param(False, "test the gripper's approach sweep of the best views' pairs against "
                                                 "the map's occupied voxels, best view first, until the best is "
                                                 "tested (step 8; off: the line of sight only)")
    tool_check_max_views: int = param(24, 'views whose pairs are tool-tested per plan, at most (step 8)', low=1)
    tool_check_max_pairs: int = param(64, "a view's pairs tool-tested, at most: an even subset when more (step 8)",
                                      low=1)

    def __post_init__(self) -> None:
        check_fields(self)


def fibonacci_patch_points(sphere: ViewSphere, n: int) -> np.ndarray:
    """n x 3 points uniform by area on the allowed patch of V (a Fibonacci lattice in (cos theta, phi))."""
    i = np.arange(n, dtype=np.float64)
    ct_hi, ct_lo = np.cos(np.radians(sphere.theta_min_deg)), np.cos(np.radians(sphere.theta_max_deg))
    ct = ct_hi - (i + 0.5) / n * (ct_hi - ct_lo)
    frac = np.mod(i / _GOLDEN, 1.0)
    phi = sphere.phi_min_deg + frac * (sphere.phi_max_deg - sphere.phi_min_deg)
    return sphere.position(np.degrees(np.arccos(np.clip(ct, -1.0, 1.0))), phi)


def fibonacci_cone_directions(half_angle_deg: float, n: int) -> np.ndarray:
    """n x 3 unit directions uniform by solid angle in a cone of ``half_angle_deg`` around +z."""
    i = np.arange(n, dtype=np.float64)
    cos_t = 1.0 - (i + 0.5) / n * (1.0 - np.cos(np.radians(half_angle_deg)))
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t ** 2))
    az = 2.0 * np.pi * i / _GOLDEN ** 2
    return np.stack([sin_t * np.cos(az), sin_t * np.sin(az), cos_t], axis=1)


def cone_rays(positions: np.ndarray, look_at: np.ndarray, cone: np.ndarray) -> np.ndarray:
    """N x K x 3 unit ray directions (world): the cone ``cone`` (K x 3, around +z, ``fibonacci_cone_directions``)
    turned onto each view's optical axis, from ``positions`` (N x 3, m) towards ``look_at`` (N x 3, m). The frame
    around the axis is any orthonormal one: the cone is symmetric, so the camera's roll does not matter."""
    axis = look_at - positions
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    helper = np.where(np.abs(axis[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    ex = np.cross(helper, axis)
    ex /= np.linalg.norm(ex, axis=1, keepdims=True)
    ey = np.cross(axis, ex)
    return (cone[None, :, 0:1] * ex[:, None, :] + cone[None, :, 1:2] * ey[:, None, :]
            + cone[None, :, 2:3] * axis[:, None, :])


def smooth_occupied_region(occupied: np.ndarray, kernel_cells: int = 3) -> np.ndarray:
    """Occupied support-plane region [iy, ix] bool, its self-intersecting contours smoothed (seed §3.2).

    The contours of the occupied components are found (cv2, with holes). A pixel contour that passes a pixel twice, or
    encloses no area, is a self-intersecting / degenerate polygon; its component is smoothed by a dilation followed by
    an erosion (closing) with a ``kernel_cells`` ellipse. The result contains the input: observed cells stay known.
    """
    img = np.ascontiguousarray(occupied, dtype=np.uint8)
    if not img.any():
        return img.astype(bool)
    contours, _ = cv2.findContours(img, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    w = img.shape[1] + 1
    flagged = np.zeros_like(img)
    for cnt in contours:
        pts = cnt[:, 0, :]
        codes = pts[:, 1].astype(np.int64) * w + pts[:, 0]
        if len(pts) < 3 or np.unique(codes).size < len(codes) or cv2.contourArea(cnt) <= 0.0:
            flagged[pts[:, 1], pts[:, 0]] = 1
    if not flagged.any():
        return img.astype(bool)
    # the whole components touched by a flagged contour
    n, labels = cv2.connectedComponents(img, connectivity=8)
    bad = np.unique(labels[flagged.astype(bool)])
    bad = bad[bad > 0]
    comp = np.isin(labels, bad).astype(np.uint8)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kernel_cells, kernel_cells))
    closed = cv2.erode(cv2.dilate(comp, k), k)
    return img.astype(bool) | closed.astype(bool)


def validate_params(p: AvplugParams) -> None:
    """ParamError (a ValueError) naming the first out-of-range field (AvplugParams validates itself on creation;
    this re-checks an instance built elsewhere)."""
    check_fields(p)


class AvplugPlanner:
    """AVPLUG view planner (module docstring). Precomputes footprints, kernels and ray direction sets at init."""

    uses_map = True

    def __init__(self, sphere: ViewSphere, target_mesh: trimesh.Trimesh, params: AvplugParams = AvplugParams(),
                 grasp_params: SuctionGraspParams = SuctionGraspParams()):
        validate_params(params)
        self.sphere = sphere
        self.params = params
        self.grasp_params = grasp_params  # step 8: the grasp planner's psi, cup and planarity threshold
        # the seen surface's rings: with the grasp planner's sensor noise model, or as if the sensor were exact
        self._observed_grasp_params = (grasp_params if params.graspability_noise_model else dataclasses.replace(
            grasp_params, depth_noise_base_m=0.0, depth_noise_quad_m_per_m2=0.0))
        self.footprints: list[Footprint] = compute_footprints(
            target_mesh, params.num_rotations, params.max_stable_poses, params.min_pose_probability)
        self._kernels: dict[float, list[tuple[np.ndarray, tuple[int, int]]]] = {}  # per resolution, on first use
        self.patch_points = fibonacci_patch_points(sphere, params.num_outward_directions)
        self.cone_directions = fibonacci_cone_directions(params.fov_cone_half_angle_deg, params.num_cone_rays)
        self.initial_view: Optional[View] = None
        self._seen_target_points = np.zeros((0, 3))
        self._planning_points = np.zeros((0, 3))  # the target points the last candidate_locations used
        self._visited = VisitedViews(params.min_revisit_angle_deg)  # since the last recovery
        self._refused = VisitedViews(max(params.min_revisit_angle_deg, REFUSED_VIEW_ANGLE_DEG))  # whole episode
        self._target_seen = VisitedViews(params.min_revisit_angle_deg)  # whole episode (keep_target_seen_visits)
        self._answered_zero_gain = False  # the last plan asked for a recovery (the map has been reset since)
        self._gain_state = None  # step 8: (GraspabilityResult, SurfaceElements) of the plan in progress
        self.grasp_model: Optional[grasp_gain.GraspabilityModel] = None
        if params.graspability_gain:  # step 8: the mesh's graspable surface (cached per mesh) and its registrar
            self.grasp_model = grasp_gain.graspability_model(target_mesh, params.graspability_elements, grasp_params)
            if params.graspability_model_weight > 0.0:
                grasp_gain.gain_registrar(self.grasp_model)
        self._clear_grasp_memory()

    # ----------------------------------------------------------------------------------------------------- state
    def reset(self, initial_view: View) -> None:
        """New episode: forget the target points seen so far; keep the initial view (for reports)."""
        self.initial_view = initial_view
        self._seen_target_points = np.zeros((0, 3))
        self._planning_points = np.zeros((0, 3))
        self._visited.clear()
        self._visited.add(initial_view)
        self._refused.clear()
        self._target_seen.clear()
        self._answered_zero_gain = False
        self._clear_grasp_memory()

    def note_refused(self, view: View) -> None:
        """The arm could not reach ``view``: never offer it (or a view this close to it) again this episode."""
        self._refused.add(view)

    def visited_mask(self, positions: np.ndarray, look_at: np.ndarray) -> np.ndarray:
        """N bool: the candidate (p, c) lies within ``min_revisit_angle_deg`` of a visited view in both camera
        position direction (from the sphere centre) and optical axis (module docstring, step 6), or near a view the
        arm refused, or near a view that showed the target (``keep_target_seen_visits``)."""
        return (self._visited.mask(positions, look_at) | self._refused.mask(positions, look_at)
                | self._target_seen.mask(positions, look_at))

    def _remember(self, pts: np.ndarray) -> np.ndarray:
        """Merge the frame's target points into the episode's (1 cm voxel-deduplicated, capped); return the points
        to plan with: the frame's, or the remembered ones when the frame has none."""
        p = self.params
        if not p.remember_target_points:
            return pts
        if len(pts):
            allp = np.concatenate([self._seen_target_points, pts])
            # one int64 per 1 cm voxel (a 1-D unique: the rows' unique on axis 0 sorts lexically, ~10x slower)
            _, first = np.unique(cell_keys(allp, 0.01), return_index=True)
            merged = allp[np.sort(first)]
            if len(merged) > p.max_target_points:
                merged = merged[:: int(np.ceil(len(merged) / p.max_target_points))]
            self._seen_target_points = merged
            return pts
        return self._seen_target_points

    # ------------------------------------------------------------------------------------------- step 8 state
    def _clear_grasp_memory(self) -> None:
        self._fine_points = np.zeros((0, 3))  # observed target points, FINE_SPACING_M-deduplicated
        self._fine_cams = np.zeros((0, 3))  # the camera position of each (NaN: unknown)
        self._fine_keys = np.zeros(0, dtype=np.int64)
        self._fine_version = 0
        self._registration = None
        self._elements_cache: Optional[tuple] = None  # (version, plane z, resolution, elements, info)

    def _remember_fine(self, pts: np.ndarray, current_view: Optional[View]) -> np.ndarray:
        """Step 8: merge the frame's target points into the fine memory (or replace it without
        ``remember_target_points``); returns the frame's points that were new."""
        if len(pts) == 0:
            if not self.params.remember_target_points and len(self._fine_points):
                self._fine_points, self._fine_cams = np.zeros((0, 3)), np.zeros((0, 3))
                self._fine_keys = np.zeros(0, dtype=np.int64)
                self._fine_version += 1
            return pts
        pts = pts[:: int(np.ceil(len(pts) / grasp_gain.MAX_FINE_POINTS))]
        keys, first = np.unique(cell_keys(pts, grasp_gain.FINE_SPACING_M), return_index=True)
        cam = np.full(3, np.nan) if current_view is None else current_view.p
        if self.params.remember_target_points:
            new = ~np.isin(keys, self._fine_keys, assume_unique=True)
            if not new.any():
                return pts[:0]
            sel = np.sort(first[new])
            self._fine_points = np.concatenate([self._fine_points, pts[sel]])
            self._fine_cams = np.concatenate([self._fine_cams, np.broadcast_to(cam, (len(sel), 3))])
            if len(self._fine_points) > grasp_gain.MAX_FINE_POINTS:
                step = int(np.ceil(len(self._fine_points) / grasp_gain.MAX_FINE_POINTS))
                self._fine_points, self._fine_cams = self._fine_points[::step], self._fine_cams[::step]
            self._fine_keys = np.unique(cell_keys(self._fine_points, grasp_gain.FINE_SPACING_M))
            self._fine_version += 1
            return pts[sel]
        sel = np.sort(first)
        self._fine_points, self._fine_cams = pts[sel], np.broadcast_to(cam, (len(sel), 3)).copy()
        self._fine_keys = keys
        self._fine_version += 1
        return self._fine_points

    def surface_elements(self, sl, new_points: np.ndarray) -> tuple[grasp_gain.SurfaceElements, dict]:
        """Step 8: the target's graspable surface elements (observed, plus the registered model's unseen part) and
        scalars for ``info``; recomputed only when the fine memory changed. The registration is kept while the
        new points fit it (``graspability.registration_fits``), else redone on all kept points."""
        p, model = self.params, self.grasp_model
        key = (self._fine_version, float(sl.z_m), float(sl.resolution_m))
        if self._elements_cache is not None and self._elements_cache[0] == key:
            return self._elements_cache[1], {**self._elements_cache[2], 'registered': False}
        cloud = self._fine_points
        tree = cKDTree(cloud) if len(cloud) else None
        obs = (grasp_gain.observed_elements(cloud, self._fine_cams, tree, model.element_spacing_m,
                                            self._observed_grasp_params)
               if tree is not None else grasp_gain.SurfaceElements.empty())
        info = {'graspability_observed_elements': len(obs), 'graspability_model_elements': 0,
                'registration_inlier_fraction': None, 'registration_confidence': 0.0, 'registered': False}
        parts = [obs]
        if p.graspability_model_weight > 0.0 and len(cloud) >= grasp_gain.MIN_REGISTRATION_POINTS:
            reg = self._registration
            if reg is None or not grasp_gain.registration_fits(model, reg, new_points):
                try:
                    reg = grasp_gain.register(model, cloud)
                except ValueError:
                    reg = None
                info['registered'] = True
            self._registration = reg
            if reg is not None:
                conf = p.graspability_model_weight * reg.inlier_fraction * (0.5 if reg.surface_ambiguous else 1.0)
                unseen = grasp_gain.unseen_model_elements(model, reg, tree, conf, float(sl.z_m)
                                                          + self.grasp_params.cup_diameter_m / 2.0)
                parts.append(unseen)
                info.update(graspability_model_elements=len(unseen),
                            registration_inlier_fraction=float(reg.inlier_fraction), registration_confidence=conf)
        elements = grasp_gain.SurfaceElements.concatenate(parts)
        self._elements_cache = (key, elements, info)
        return elements, info

    def reference_area_m2(self) -> float:
        """A_ref (step 8): ``graspability_reference_cups`` cup areas, capped at the model's best single-view
        graspable area."""
        r = self.grasp_params.cup_diameter_m / 2.0
        a = self.params.graspability_reference_cups * np.pi * r * r
        best = self.grasp_model.best_view_area_m2 if self.grasp_model is not None else 0.0
        return min(a, best) if best > 0.0 else a

    def graspability(self, occ_map, sl, positions: np.ndarray, look_at: np.ndarray,
                     elements: grasp_gain.SurfaceElements) -> grasp_gain.GraspabilityResult:
        """G of each view (p, c) over the elements (step 8, ``graspability.graspability``)."""
        p, gp = self.params, self.grasp_params
        return grasp_gain.graspability(occ_map, positions, look_at, elements, gp.max_normal_angle_deg,
                                       p.fov_cone_half_angle_deg, p.graspability_unknown_prior,
                                       self.reference_area_m2(), 1.75 * float(sl.resolution_m),
                                       gp.gripper_length_m, p.max_graspability_rays)

    def _kernels_for(self, resolution_m: float) -> list[tuple[np.ndarray, tuple[int, int]]]:
        key = round(float(resolution_m), 9)
        if key not in self._kernels:
            self._kernels[key] = [footprint_kernel(f.polygon_xy_m, resolution_m) for f in self.footprints]
        return self._kernels[key]

    # --------------------------------------------------------------------------------------------------- step 1
    def _cell_centres(self, sl) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ny, nx = sl.states.shape
        res = float(sl.resolution_m)
        xs = float(sl.origin_xy[0]) + (np.arange(nx) + 0.5) * res
        ys = float(sl.origin_xy[1]) + (np.arange(ny) + 0.5) * res
        h = self.sphere.worksurface_half_extent_m + 1e-9
        on_ws = (np.abs(ys)[:, None] <= h) & (np.abs(xs)[None, :] <= h)
        return xs, ys, on_ws

    def location_distribution(self, sl) -> np.ndarray:
        """Fully-occluded location distribution [iy, ix] float64 on the slice: sums to 1, or all zeros when the
        target's footprint fits in no unknown region of the worksurface."""
        states = np.asarray(sl.states)
        _, _, on_ws = self._cell_centres(sl)
        occupied = smooth_occupied_region(states == OCCUPIED, self.params.smoothing_kernel_cells)
        known = (occupied | (states == FREE) | ~on_ws).astype(np.uint8)
        free_cells = (states == UNKNOWN) & on_ws & ~occupied
        dist = np.zeros(states.shape, dtype=np.float64)
        if not free_cells.any():
            return dist
        for fp, (kernel, anchor) in zip(self.footprints, self._kernels_for(sl.resolution_m)):
            # cells off the slice carry no information: the default border leaves them unknown
            seen_if_there = cv2.dilate(known, kernel, anchor=anchor)
            dist += fp.weight * (free_cells & (seen_if_there == 0))
        total = dist.sum()
        return dist / total if total > 0 else dist

    def candidate_locations(self, sl, target_points_world: np.ndarray, rng: np.random.Generator
                            ) -> tuple[np.ndarray, dict]:
        """U: M x 3 world points (z = 0) on unknown worksurface cells, and info {'case', 'fallback', 'support'}."""
        p = self.params
        states = np.asarray(sl.states)
        xs, ys, on_ws = self._cell_centres(sl)
        info: dict = {'case': 'full', 'fallback': False}
        pts = np.asarray(target_points_world, dtype=np.float64).reshape(-1, 3)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        visible_now = len(pts) > 0
        pts = self._remember(pts)
        self._planning_points = pts
        weights = None
        if len(pts):
            info['case'] = 'partial' if visible_now else 'partial_remembered'
            if len(pts) > p.max_target_points:
                pts = pts[:: int(np.ceil(len(pts) / p.max_target_points))]
            iy, ix = np.nonzero((states == UNKNOWN) & on_ws)
            d, _ = _query_tree(pts[:, :2]).query(np.stack([xs[ix], ys[iy]], axis=1), k=1,
                                             distance_upper_bound=p.partial_distance_threshold_m)
            near = np.isfinite(d) & (d <= p.partial_distance_threshold_m)
            iy, ix = iy[near], ix[near]
            if len(iy) == 0:
                info['fallback'] = True
        if not len(pts) or info['fallback']:
            dist = self.location_distribution(sl)
            iy, ix = np.nonzero(dist > 0)
            weights = dist[iy, ix]
        info['support'] = int(len(iy))
        if len(iy) == 0:
            return np.zeros((0, 3)), info
        m = min(p.num_candidate_locations, len(iy))
        pick = rng.choice(len(iy), size=m, replace=False, p=None if weights is None else weights / weights.sum())
        pick = np.sort(pick)  # order does not matter; sorting keeps later stages independent of draw order
        U = np.stack([xs[ix[pick]], ys[iy[pick]], np.zeros(m)], axis=1)
        return U, info

    # --------------------------------------------------------------------------------------------------- step 2
    def outward_candidates(self, occ_map, U: np.ndarray, plane_z_m: float, resolution_m: float
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Clear outward rays from U to the patch points. Returns (positions N x 3 on V, look-at points N x 3 (= u),
        location index N) of the candidate vectors v = (p, -d)."""
        if len(U) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
        z_top = plane_z_m + 0.51 * resolution_m  # just above the support-plane voxel layer
        Q = self.patch_points[self.patch_points[:, 2] > z_top + 1e-6]
        d = Q[None, :, :] - U[:, None, :]  # M x D x 3
        d /= np.linalg.norm(d, axis=2, keepdims=True)
        t0 = (z_top - U[:, None, 2]) / d[..., 2]  # where the ray leaves the plane layer
        origins = U[:, None, :] + d * t0[..., None]
        lengths = np.linalg.norm(Q[None, :, :] - origins, axis=2)
        res = occ_map.raycast(origins.reshape(-1, 3), d.reshape(-1, 3), lengths.reshape(-1))
        clear = ~np.asarray(res.hit, dtype=bool).reshape(len(U), len(Q))
        iu, iq = np.nonzero(clear)
        return Q[iq], U[iu], iu

    def target_view_candidates(self, occ_map, sl, target_points: np.ndarray, rng: np.random.Generator
                               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Views whose optical axis passes through target points (module docstring, step 6). Returns (positions
        N x 3 on V, look-at points N x 3 on the worksurface, the aimed target points N x 3)."""
        p = self.params
        empty = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)))
        pts = np.asarray(target_points, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:
            return empty
        k = min(p.num_target_view_points, len(pts))
        T = pts[np.sort(rng.choice(len(pts), size=k, replace=False))]
        res = float(sl.resolution_m)
        plane_z = float(sl.z_m)
        Q = self.patch_points
        d = Q[None, :, :] - T[:, None, :]  # K x D x 3
        dist = np.linalg.norm(d, axis=2)
        d /= dist[..., None]
        offset = 1.75 * res  # leave the target point's own (occupied) voxel
        ok = (Q[None, :, 2] > T[:, None, 2] + 1e-3) & (dist > offset + 1e-6)
        ik, iq = np.nonzero(ok)
        if len(ik) == 0:
            return empty
        dirs = d[ik, iq]
        origins = T[ik] + dirs * offset
        r = occ_map.raycast(origins, dirs, dist[ik, iq] - offset)
        clear = ~np.asarray(r.hit, dtype=bool)
        ik, iq = ik[clear], iq[clear]
        P, Tt = Q[iq], T[ik]
        s = (P[:, 2] - plane_z) / (P[:, 2] - Tt[:, 2])  # the line p -> t meets the plane at p + s (t - p)
        C = P + (Tt - P) * s[:, None]
        C[:, 2] = plane_z
        on_ws = self.sphere.on_worksurface(C[:, :2])
        return P[on_ws], C[on_ws], Tt[on_ws]

    def neighbourhood_mask(self, sl, target_points: np.ndarray) -> np.ndarray:
        """[iy, ix] bool: slice cells whose centre is within ``partial_distance_threshold_m`` (xy) of a target
        point."""
        xs, ys, _ = self._cell_centres(sl)
        r = self.params.partial_distance_threshold_m
        txy = np.asarray(target_points, dtype=np.float64)[:, :2]
        mask = np.zeros((len(ys), len(xs)), dtype=bool)
        if len(txy) == 0:
            return mask
        # only the cells in the points' bounding box grown by r can be that close: query those alone
        lo, hi = txy.min(axis=0) - r, txy.max(axis=0) + r
        jx = np.flatnonzero((xs >= lo[0]) & (xs <= hi[0]))
        jy = np.flatnonzero((ys >= lo[1]) & (ys <= hi[1]))
        if len(jx) == 0 or len(jy) == 0:
            return mask
        gx, gy = np.meshgrid(xs[jx], ys[jy])
        d, _ = _query_tree(txy).query(np.stack([gx.ravel(), gy.ravel()], axis=1), k=1, distance_upper_bound=r)
        mask[np.ix_(jy, jx)] = (np.isfinite(d) & (d <= r)).reshape(gx.shape)
        return mask

    # --------------------------------------------------------------------------------------------------- step 3
    def information_gain(self, occ_map, sl, positions: np.ndarray, look_at: np.ndarray,
                         occlusion_aware: Optional[bool] = None, cell_mask: Optional[np.ndarray] = None
                         ) -> np.ndarray:
        """Delta I in [0, 1] of each view (p, c): unknown fraction of the distinct worksurface cells its FOV-cone rays
        reach on the support plane (module docstring, step 3); with ``cell_mask`` ([iy, ix] bool) only those cells
        count (the target views' neighbourhood gain, step 6)."""
        n = len(positions)
        if n == 0:
            return np.zeros(0)
        aware = self.params.occlusion_aware_gain if occlusion_aware is None else occlusion_aware
        states = np.asarray(sl.states)
        ny, nx = states.shape
        res = float(sl.resolution_m)
        plane_z = float(sl.z_m)
        dirs = cone_rays(positions, look_at, self.cone_directions)  # N x K x 3
        dz = dirs[..., 2]
        down = dz < -1e-9
        safe_dz = np.where(down, dz, -1.0)
        t_plane = (plane_z - positions[:, None, 2]) / safe_dz
        hit_xy = positions[:, None, :2] + dirs[..., :2] * t_plane[..., None]
        ix = np.floor((hit_xy[..., 0] - float(sl.origin_xy[0])) / res).astype(np.int64)
        iy = np.floor((hit_xy[..., 1] - float(sl.origin_xy[1])) / res).astype(np.int64)
        h = self.sphere.worksurface_half_extent_m + 1e-9
        valid = down & (t_plane > 0) & (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny) \
            & (np.abs(hit_xy[..., 0]) <= h + 0.5 * res) & (np.abs(hit_xy[..., 1]) <= h + 0.5 * res)
        if cell_mask is not None:
            valid &= np.asarray(cell_mask, dtype=bool)[np.clip(iy, 0, ny - 1), np.clip(ix, 0, nx - 1)]
        if aware and valid.any():
            vi, vk = np.nonzero(valid)
            z_top = plane_z + 0.51 * res
            t_top = (z_top - positions[vi, 2]) / dz[vi, vk]
            r = occ_map.raycast(positions[vi], dirs[vi, vk], np.maximum(t_top, 0.0))
            blocked = np.asarray(r.hit, dtype=bool)
            valid[vi[blocked], vk[blocked]] = False
        vi, vk = np.nonzero(valid)
        if len(vi) == 0:
            return np.zeros(n)
        cell = iy[vi, vk] * nx + ix[vi, vk]
        key = np.unique(vi.astype(np.int64) * (nx * ny) + cell)  # distinct (view, cell) pairs
        view_of = key // (nx * ny)
        unknown = states.reshape(-1)[key % (nx * ny)] == UNKNOWN
        reached = np.bincount(view_of, minlength=n).astype(np.float64)
        unk = np.bincount(view_of, weights=unknown.astype(np.float64), minlength=n)
        return np.divide(unk, reached, out=np.zeros(n), where=reached > 0)

    # --------------------------------------------------------------------------------------------------- step 4
    def objective(self, gains: np.ndarray, positions: np.ndarray, current_view: Optional[View]) -> np.ndarray:
        """alpha * Delta I - (1 - alpha) * L / (pi r); L = geodesic distance (m) from the current camera position."""
        a = float(self.params.alpha)
        if current_view is None or len(positions) == 0:
            return a * gains
        L = self.sphere.geodesic(current_view.p[None, :], positions) / (np.pi * self.sphere.radius_m)
        return a * gains - (1.0 - a) * L

    # --------------------------------------------------------------------------------------------------- step 8
    def _graspability_step(self, occ_map, sl, target_points_world, current_view, tpts, P, C, gains, is_target,
                           info):
        """Step 8: remember the frame's points finely, build the surface elements, add the grasp views (Delta I
        0: they are there for G) and compute G for every candidate. Returns (G, P, C, gains, is_target, is_grasp)."""
        p = self.params
        fp = np.asarray(target_points_world, dtype=np.float64).reshape(-1, 3)
        fp = fp[np.all(np.isfinite(fp), axis=1)]
        new_pts = self._remember_fine(fp, current_view)
        is_grasp = np.zeros(len(P), dtype=bool)
        info['num_grasp_views'] = 0
        info['graspability_rays'] = 0
        if not len(tpts) or not len(self._fine_points):
            return np.zeros(len(P)), P, C, gains, is_target, is_grasp
        elements, ginfo = self.surface_elements(sl, new_pts)
        info.update(ginfo)
        if not len(elements):
            return np.zeros(len(P)), P, C, gains, is_target, is_grasp
        Pg, Cg, _ = grasp_gain.grasp_view_candidates(self.sphere, elements, p.num_grasp_views,
                                                     p.grasp_view_tilt_deg, float(sl.z_m),
                                                     p.grasp_view_off_axis_deg)
        info['num_grasp_views'] = int(len(Pg))
        ng = len(Pg)
        P, C = np.concatenate([P, Pg]), np.concatenate([C, Cg])
        gains = np.concatenate([gains, np.zeros(ng)])
        is_target = np.concatenate([is_target, np.ones(ng, dtype=bool)])
        is_grasp = np.concatenate([is_grasp, np.ones(ng, dtype=bool)])
        res = self.graspability(occ_map, sl, P, C, elements)
        info['graspability_rays'] = res.num_rays
        self._gain_state = (res, elements)
        return res.gain.copy(), P, C, gains, is_target, is_grasp

    def _tool_checked(self, occ_map, useful: np.ndarray, G: np.ndarray, scores: np.ndarray, gains: np.ndarray,
                      P: np.ndarray, C: np.ndarray, info: dict) -> None:
        """Step 8's tool test (``graspability_tool_check``), lazily: G with the tool's approach sweeps tested
        (``graspability.tool_checked_gain``) is at most the untested G, so the best-ranked useful view is tested
        and re-scored until the best one is a tested view (or ``tool_check_max_views`` were tested). G and
        scores change in place."""
        p = self.params
        res, elements = self._gain_state
        a_ref = self.reference_area_m2()
        tested = np.zeros(len(P), dtype=bool)
        tool = None
        n_tested = n_lowered = 0
        while n_tested < p.tool_check_max_views:
            best = useful[np.lexsort((-gains[useful], -G[useful], -scores[useful]))[0]]
            if tested[best] or G[best] <= 0.0:
                break
            if tool is None:  # one reach for every view: the farthest camera is on V
                tool = grasp_gain.ToolSweeps.build(occ_map, elements, self.grasp_params,
                                                   self.sphere.radius_m + self.grasp_params.gripper.length_m)
            g = grasp_gain.tool_checked_gain(res, int(best), P[best], C[best], elements, tool, a_ref,
                                             p.tool_check_max_pairs)
            tested[best] = True
            n_tested += 1
            if g < G[best]:
                n_lowered += 1
                scores[best] += float(p.alpha) * p.graspability_weight * (g - G[best])
                G[best] = g
        info['tool_checked_views'] = n_tested
        info['tool_blocked_views'] = n_lowered

    # ------------------------------------------------------------------------------------------------------ plan
    def plan(self, occ_map, target_points_world: np.ndarray, current_view: Optional[View],
             rng: np.random.Generator) -> ViewPlan:
        """Next view: ``ViewPlan('ok', ranked views)`` or ``ViewPlan('zero_gain')`` (recovery: reset the map)."""
        p = self.params
        t = {}
        t_start = time.perf_counter()
        sl = occ_map.support_plane_slice()
        t['slice'] = time.perf_counter()
        U, info = self.candidate_locations(sl, target_points_world, rng)
        t['candidates'] = time.perf_counter()
        P, C, iu = self.outward_candidates(occ_map, U, float(sl.z_m), float(sl.resolution_m))
        info['num_locations'] = int(len(U))
        info['num_clear_rays'] = int(len(P))
        if len(P) > p.max_candidate_views:
            keep = np.sort(rng.choice(len(P), size=p.max_candidate_views, replace=False))
            P, C, iu = P[keep], C[keep], iu[keep]
        t['outward_rays'] = time.perf_counter()
        gains = self.information_gain(occ_map, sl, P, C)
        t['gain'] = time.perf_counter()
        is_target = np.zeros(len(P), dtype=bool)
        info['num_target_views'] = 0
        tpts = self._planning_points
        if p.target_views and len(tpts):
            Pt, Ct, _ = self.target_view_candidates(occ_map, sl, tpts, rng)
            if len(Pt) > p.max_candidate_views:
                keep = np.sort(rng.choice(len(Pt), size=p.max_candidate_views, replace=False))
                Pt, Ct = Pt[keep], Ct[keep]
            gt = self.information_gain(occ_map, sl, Pt, Ct, cell_mask=self.neighbourhood_mask(sl, tpts))
            info['num_target_views'] = int(len(Pt))
            P, C = np.concatenate([P, Pt]), np.concatenate([C, Ct])
            gains = np.concatenate([gains, gt])
            is_target = np.concatenate([is_target, np.ones(len(Pt), dtype=bool)])
            t['target_views'] = time.perf_counter()
        G = np.zeros(len(P))
        self._gain_state = None
        if p.graspability_gain:  # step 8
            G, P, C, gains, is_target, is_grasp = self._graspability_step(occ_map, sl, target_points_world,
                                                                          current_view, tpts, P, C, gains,
                                                                          is_target, info)
            t['graspability'] = time.perf_counter()
        self._visited.add(current_view)
        if p.keep_target_seen_visits and len(target_points_world):
            # the planner is asked only when no grasp cleared the threshold: the target was seen from here and is
            # not graspable from here, and a map reset changes neither (without this, the views after each
            # recovery repeated those before it until H: issue 11's counter rollouts that only AVPLUG failed)
            self._target_seen.add(current_view)
        scores = self.objective(gains + p.graspability_weight * G if p.graspability_gain else gains, P, current_view)
        fresh = ~self.visited_mask(P, C)
        info['num_revisits_dropped'] = int((~fresh).sum())
        useful, info['target_views_zero_gain'] = self._useful(fresh, gains, G, is_target)
        info['target_seen_released'] = False
        if (len(useful) == 0 and self._answered_zero_gain and p.release_target_seen_when_stuck
                and len(self._target_seen)):
            # step 6's last resort: the map was reset after our last answer and still only views kept visited for
            # having shown the target are left. Ending here would give up with steps left, while a second look from
            # one of them still sees another frame (a noisy sensor's, or a map rebuilt since), so they are
            # offered again, as after any other recovery.
            self._target_seen.clear()
            fresh = ~self.visited_mask(P, C)
            useful, info['target_views_zero_gain'] = self._useful(fresh, gains, G, is_target)
            info['target_seen_released'] = True
        if p.graspability_gain and p.graspability_tool_check and len(useful) and self._gain_state is not None:
            self._tool_checked(occ_map, useful, G, scores, gains, P, C, info)
        if p.graspability_gain:
            order = useful[np.lexsort((-gains[useful], -G[useful], -scores[useful]))][: p.max_ranked_views]
            info['candidate_graspability'] = G
            info['candidate_is_grasp_view'] = is_grasp
            info['ranked_graspability'] = G[order]
            info['chosen_graspability'] = float(G[order[0]]) if len(order) else 0.0
        else:
            order = useful[np.lexsort((-gains[useful], -scores[useful]))][: p.max_ranked_views]
        t['rank'] = time.perf_counter()
        timings, prev = {}, t_start
        for name, stamp in t.items():
            timings[name] = 1e3 * (stamp - prev)
            prev = stamp
        timings['total'] = 1e3 * (prev - t_start)
        info['num_candidate_views'] = int(len(P))
        info['resolution_m'] = float(sl.resolution_m)
        info['candidate_positions'] = P
        info['candidate_look_at'] = C
        info['candidate_gains'] = gains
        info['candidate_is_target_view'] = is_target
        info['locations'] = U
        info['chosen_is_target_view'] = bool(len(order) and is_target[order[0]])
        self._answered_zero_gain = len(order) == 0
        if len(order) == 0:
            # recovery: the caller resets the map; visits before it no longer count, except where the camera is
            self._visited.clear(keep_last=current_view is not None)
            return ViewPlan('zero_gain', [], np.zeros(0), np.zeros(0), timings, info)
        views = [View.from_arrays(P[i], C[i]) for i in order]
        return ViewPlan('ok', views, gains[order], scores[order], timings, info)

    def _useful(self, fresh: np.ndarray, gains: np.ndarray, G: np.ndarray,
                is_target: np.ndarray) -> tuple[np.ndarray, bool]:
        """(indices of the candidates worth ranking, whether they are step 6's zero-gain target views): the fresh
        ones with a positive gain (Delta I, or G with the graspability gain); none such but fresh target views: those
        (a new direction onto the target instead of a reset)."""
        positive = (gains > 0.0) | (G > 0.0) if self.params.graspability_gain else gains > 0.0
        useful = np.nonzero(fresh & positive)[0]
        if len(useful) == 0 and (fresh & is_target).any():
            return np.nonzero(fresh & is_target)[0], True
        return useful, False
