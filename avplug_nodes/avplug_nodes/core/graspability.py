"""The graspability gain G(v) of AVPLUG (``view_planner`` step 8): the expected graspable target area that a
candidate view v = (p, c) offers the suction grasp planner (``core.suction_grasp``). ROS-free, numpy + scipy.

Surface elements: small patches of the target's surface, each with a position x, an outward unit normal n, the area
a (m^2) on which the suction cup's ring would seal (0 elsewhere) and a confidence w in [0, 1]:

* **observed**: the target points seen so far (the planner keeps them ``FINE_SPACING_M``-voxel-deduplicated, each
  with the position of the camera that saw it), grouped into cells of the element spacing s
  (``GraspabilityModel.element_spacing_m`` = sqrt(model area / the planner's ``graspability_elements``)).
  At each cell's first point, the grasp planner's two tests (``local_planarity``): the normal, a PCA of the points
  within its ``normal_radius_m`` (oriented towards the point's camera), and the ring: the plane fitted to the points
  in the annulus [r / 2, r] around the point, r the cup radius (``cup_diameter_m`` / 2 of ``SuctionGraspParams``:
  Dex-Net 3.0's 15 mm cup). The ring seals where its points surround the point (no angular gap above 120 deg: not
  across the silhouette), its plane is within psi of the normal, and the grasp planner's own quality
  q = clip(1 - e / ``planarity_scale_m``, 0, 1) of the ring points' RMS distance e from that plane reaches its
  ``quality_threshold`` (a ring across a box's edge bends: e is large; a ring on a sphere is planar). With a noisy
  sensor (the grasp planner's ``depth_noise_*`` fields) e first loses the points' axial noise, as in the grasp
  planner (``point_noise_variance_m2``). Its area a = (points in the cell) x pi r^2 / (points within r) (the local
  point density); w = 1.
* **model** (``GraspabilityModel``, once per mesh): the known mesh sampled every ``MODEL_SAMPLE_SPACING_M`` (the
  registration's stratified sampler), each sample's seal from the same two tests on the samples, its normal
  agreeing with the face normal within psi; samples grouped into cells of s per normal class (so a cell at a
  box's edge splits by face); a = planar samples x their area. Placed by the registration of the mesh to the visible
  points (``core.target_registration``: stable poses x yaws, planar ICP); only the **unseen** part counts (elements
  farther than s / 2 from every observed point, and at least r above the support plane, where the ring would hit
  the table), with w = ``model_weight`` x the registration's inlier fraction, halved when the registration is
  ``surface_ambiguous`` (equally good fits put the hidden surface in different places).

Per (view, element) pair (``graspability``), element j counts for view v when
1. its normal lies within psi (the grasp planner's ``max_normal_angle_deg``, 15 deg) of the view's approach, the
   optical axis -d = unit(c - p): the grasp planner accepts a contact only when its normal and its ring's plane
   normal are within psi of the optical axis (camera and cup are aligned);
2. it lies inside the FOV cone (``fov_half_angle_deg`` around the axis): the camera must see the contact;
3. the straight line from it to the camera is not blocked in the map: ONE vectorized ``raycast`` for every pair,
   from ``offset_m`` out of the element's own voxel to p. Blocked by an occupied voxel: f = 0; else, when an unknown
   voxel lies within ``approach_check_m`` of the element (the gripper's length: the volume the tool occupies at
   contact), f = ``unknown_prior`` (the probability that unknown space there is free; farther unknown voxels, e.g.
   never-seen air near V, do not count); else f = 1.

With the view planner's ``graspability_tool_check`` (off by default), the best-ranked views' pairs also get the
grasp planner's tool test (``ToolSweeps``, ``tool_checked_gain``): the gripper swept along the approach the grasp
planner would take to the element (its normal's line, from the camera's depth of it) against the map's occupied
voxels; a pair whose sweep meets one counts as blocked.

G(v) = A_exp / max(A_pot, A_ref) in [0, 1], with A_exp = sum_j a_j w_j f_vj (the expected graspable area) and A_pot
= sum_j a_j over the counted, unblocked pairs. A_ref = min(A*, n x pi r^2), n the planner's
``graspability_reference_cups`` (3), A* the model's largest graspable area from one approach direction
(``GraspabilityModel.best_view_area_m2``): below A_ref, G grows with the area (the bulb stand-in's best cap within
psi is only ~5 cm^2, so it is measured against that); above it, only the certainty A_exp / A_pot counts — a view
that offers enough surface is as good as one that offers more, and the travel term decides between them (the grasp
planner needs one patch, not a large one). Hence: one unknown-approach element ->
G = prior x G(free); an element 30 deg off the axis or behind an occupied voxel -> 0.

Candidate views aimed at elements along their normals (``grasp_view_candidates``): anchors spread over the elements
(farthest-point order from the largest w a), per anchor the direction u = n and six directions tilted
``tilt_deg`` (< psi) from it, one of them towards +z (a vertical face is reached by an axis that descends onto the
worksurface); p where the ray x + t u meets V, c where the line p -> x meets the support plane; kept when p lies in
V's theta / phi limits above x and c on the worksurface. Such a view's optical axis passes through the anchor with
its normal within ``tilt_deg`` of the axis: exactly what the grasp planner needs. With ``off_axis_deg`` > 0, per
anchor and direction u six more: p where the ray x + t w meets V, w = u turned ``off_axis_deg`` away from it (six
ways around u), and c where the line from p along -u meets the support plane: the axis still within ``tilt_deg``
of the normal, the anchor ``off_axis_deg`` off the image centre (keep it inside the FOV cone for G to count it).

Units: metres, m^2, degrees. Frames: world (z up, worksurface z = 0); the mesh in its object frame.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from avplug_msgs_py.sensor_spec import axial_noise_sigma_m

from avplug_nodes.core.mesh_cache import BoundedCache, mesh_digest
from avplug_nodes.core.occupancy_map import OCCUPIED, cell_keys
from avplug_nodes.core.stable_poses import stable_poses
from avplug_nodes.core.sphere import look_at_pose
from avplug_nodes.core.suction_grasp import GripperModel, PointBlocks, SuctionGraspParams, tool_axes
from avplug_nodes.core.target_registration import (RegistrationParams, TargetRegistrar, TargetRegistration,
                                                   _sample_surface, registrar_for)

FINE_SPACING_M = 0.003  # observed target points kept (voxel-deduplicated) for the local planarity
MAX_FINE_POINTS = 20000  # at most this many (strided when more)
MODEL_SAMPLE_SPACING_M = 0.003  # dense model samples for the model's planarity (count clipped below)
MODEL_SAMPLES = (2000, 20000)
MAX_NEIGHBOURS = 40  # neighbours of the PCA (a 7.5 mm disc holds ~20 points at 3 mm, up to ~35 on a tilted plane)
RING_INNER = 0.5  # the ring annulus: points from this fraction of the cup radius to the radius
RING_MAX_GAP_DEG = 120.0  # the ring's points must surround the contact: no larger angular gap between them
MIN_RING_POINTS = 6
MIN_REGISTRATION_POINTS = 30
FIT_INLIER_FRACTION = 0.9  # new points that fit the last registration this well: no re-registration
# the grasp planner's settings (``SuctionGraspParams`` fields) that G reads: its cup and tests, its sensor model and
# the tool test's gripper and margins. The view planner node declares these under the grasp planner's own names, so
# one -p / parameters-file entry configures both nodes alike.
GAIN_GRASP_FIELDS = ('cup_diameter_m', 'normal_radius_m', 'max_normal_angle_deg', 'planarity_scale_m',
                     'quality_threshold', 'depth_noise_base_m', 'depth_noise_quad_m_per_m2', 'depth_noise_z0_m',
                     'map_margin_m', 'contact_patch_radius_m',
                     *(f.name for f in dataclasses.fields(GripperModel) if f.name != 'cup_diameter_m'))
_CLASS_AXES = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0]])

# the registration the gain uses: the registrar's own search with smaller budgets (8 yaws, fewer ICP points and
# samples), over the stable poses tall enough for the points, at most ``REGISTRATION_POSES`` of them (``register``).
# Measured on the sim targets (bulb, mug, cracker box, mustard bottle; one 640 x 480 view each, 4 poses): 10-40 ms
# instead of 50-150 ms, posed surface within 0.5-1.6 mm of the truth (the mug with its handle hidden: ambiguous, as
# with the full search)
REGISTRATION_POSES = 4  # most probable distinct 'up' directions among the tall-enough stable poses
GAIN_REGISTRATION = RegistrationParams(num_yaws=8, screen_points=48, screen_budget=2000,
                                       screen_iterations=4, screen_keep=6, coarse_points=128, coarse_iterations=3,
                                       refine_top_k=2, max_points=300, refine_iterations=3, polish_points=200,
                                       polish_iterations=1, sample_spacing_m=0.004, min_samples=800,
                                       max_samples=6000)
REGISTRATION_POINTS = 1500  # observed points given to the registration (strided)


@dataclass(frozen=True)
class SurfaceElements:
    """Target surface elements (world frame): points (M, 3), unit outward normals (M, 3), graspable area_m2 (M,)
    (> 0), confidence (M,) in [0, 1], observed (M,) bool (False: the registered model's unseen surface)."""

    points: np.ndarray
    normals: np.ndarray
    area_m2: np.ndarray
    confidence: np.ndarray
    observed: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @staticmethod
    def empty() -> 'SurfaceElements':
        z3 = np.zeros((0, 3))
        return SurfaceElements(z3, z3.copy(), np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool))

    @staticmethod
    def concatenate(parts: list) -> 'SurfaceElements':
        parts = [e for e in parts if len(e)]
        if not parts:
            return SurfaceElements.empty()
        return SurfaceElements(*(np.concatenate([getattr(e, f) for e in parts])
                                 for f in ('points', 'normals', 'area_m2', 'confidence', 'observed')))


@dataclass(frozen=True)
class GraspabilityPairs:
    """The (view, element) pairs ``graspability`` counted: view (K,) and element (K,) indices, expected_m2 (K,) =
    each pair's share of A_exp (a w f, times the pair's subsampling weight), potential_m2 (K,) = its share of A_pot
    (a, 0 where an occupied voxel blocks its line of sight)."""

    view: np.ndarray
    element: np.ndarray
    expected_m2: np.ndarray
    potential_m2: np.ndarray


@dataclass(frozen=True)
class GraspabilityResult:
    """Per view: gain (N,) = G in [0, 1]; expected_area_m2 (N,) = A_exp; potential_area_m2 (N,) = A_pot;
    num_rays: the raycast's size (distinct camera position x element pairs); pairs: the counted pairs (None when
    there are none), for ``tool_checked_gain``."""

    gain: np.ndarray
    expected_area_m2: np.ndarray
    potential_area_m2: np.ndarray
    num_rays: int
    pairs: Optional[GraspabilityPairs] = None


def ring_quality(rms_m: np.ndarray, planarity_scale_m: float) -> np.ndarray:
    """The grasp planner's seal quality q = clip(1 - e / scale, 0, 1) (``core.suction_grasp`` step 3)."""
    return np.clip(1.0 - np.asarray(rms_m, dtype=np.float64) / float(planarity_scale_m), 0.0, 1.0)


@dataclass(frozen=True)
class LocalPlanarity:
    """Per centre (M,): normal (M, 3) unit, unoriented, from the points within the normal radius (the grasp
    planner's pixel normal); ring_normal (M, 3) and ring_rms_m (M,) of the plane fitted to the points in the ring
    annulus [``RING_INNER`` r, r] (the cup's seal); surrounded (M,) bool: at least ``MIN_RING_POINTS`` ring points,
    no angular gap between them (around the centre, in the normal's tangent plane) above ``RING_MAX_GAP_DEG`` (the
    ring lies on the surface all round: not across the silhouette); count (M,): the points within r."""

    normal: np.ndarray
    ring_normal: np.ndarray
    ring_rms_m: np.ndarray
    surrounded: np.ndarray
    count: np.ndarray
    ring_count: Optional[np.ndarray] = None  # (M,) points in the ring annulus
    ring_noise_var_m2: Optional[np.ndarray] = None  # (M,) their mean axial noise variance (None: a noiseless cloud)

    def surface_rms_m(self) -> np.ndarray:
        """(M,) the ring's RMS distance from its plane that the surface itself accounts for: with a noisy cloud
        (``ring_noise_var_m2``), the grasp planner's own discount first (``core.suction_grasp``, step 3): a
        least-squares plane through K points keeps (K - 3) / K of their noise variance in its mean squared
        residual."""
        if self.ring_noise_var_m2 is None or self.ring_count is None:
            return self.ring_rms_m
        k = np.maximum(self.ring_count, 3.0)
        return np.sqrt(np.maximum(self.ring_rms_m ** 2 - (k - 3.0) / k * self.ring_noise_var_m2, 0.0))

    def seals(self, grasp: SuctionGraspParams) -> np.ndarray:
        """(M,) bool: the grasp planner would accept the ring here: surrounded, q = ``ring_quality`` of the
        surface's own deviation (``surface_rms_m``) >= its threshold, and the ring's plane within psi of the
        normal."""
        cos_psi = np.cos(np.radians(grasp.max_normal_angle_deg))
        agree = np.abs((self.normal * self.ring_normal).sum(axis=1)) >= cos_psi
        return (self.surrounded & agree
                & (ring_quality(self.surface_rms_m(), grasp.planarity_scale_m) >= grasp.quality_threshold))


def _pca(X: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted PCA of (M, K, 3) points with (M, K) 0/1 weights: (unit normals (M, 3), RMS distance from the
    plane (M,)). The 3 x 3 covariances are summed component-wise (no per-point outer products)."""
    n = np.maximum(w.sum(axis=1), 1.0)
    x, y, z = X[..., 0], X[..., 1], X[..., 2]
    mx, my, mz = (w * x).sum(axis=1) / n, (w * y).sum(axis=1) / n, (w * z).sum(axis=1) / n
    dx, dy, dz = (x - mx[:, None]) * w, (y - my[:, None]) * w, (z - mz[:, None]) * w
    cov = np.empty((X.shape[0], 3, 3))
    cov[:, 0, 0] = (dx * dx).sum(axis=1)
    cov[:, 1, 1] = (dy * dy).sum(axis=1)
    cov[:, 2, 2] = (dz * dz).sum(axis=1)
    cov[:, 0, 1] = cov[:, 1, 0] = (dx * dy).sum(axis=1)
    cov[:, 0, 2] = cov[:, 2, 0] = (dx * dz).sum(axis=1)
    cov[:, 1, 2] = cov[:, 2, 1] = (dy * dz).sum(axis=1)
    evals, evecs = np.linalg.eigh(cov / n[:, None, None])
    return evecs[:, :, 0], np.sqrt(np.maximum(evals[:, 0], 0.0))


def local_planarity(cloud: np.ndarray, tree: cKDTree, centres: np.ndarray, radius_m: float,
                    normal_radius_m: float, cloud_normals: Optional[np.ndarray] = None,
                    centre_normals: Optional[np.ndarray] = None,
                    point_noise_var_m2: Optional[np.ndarray] = None) -> LocalPlanarity:
    """The grasp planner's two local tests on a point cloud (vectorized over the centres): the normal from the points
    within ``normal_radius_m`` and the plane of the ring of radius ``radius_m`` (``LocalPlanarity``). With
    ``cloud_normals`` / ``centre_normals`` (a model's face normals) only the neighbours on the centre's side count
    (n_i . n_c > 0: the far side of a thin wall, e.g. a mug's inner surface 5 mm away, is not under the ring).
    ``point_noise_var_m2`` (per cloud point, m^2): the sensor's axial noise variance of each point, averaged over
    each ring (``LocalPlanarity.ring_noise_var_m2``) so that ``seals`` discounts it as the grasp planner does."""
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    m = c.shape[0]
    if m == 0 or len(cloud) == 0:
        z3 = np.zeros((m, 3))
        return LocalPlanarity(z3, z3.copy(), np.full(m, np.inf), np.zeros(m, dtype=bool), np.zeros(m))
    k = int(min(MAX_NEIGHBOURS, len(cloud)))
    d, idx = tree.query(c, k=k, distance_upper_bound=radius_m, workers=1)
    d, idx = d.reshape(m, k), idx.reshape(m, k)
    valid = np.isfinite(d)
    safe = np.where(valid, idx, 0)
    if cloud_normals is not None and centre_normals is not None:
        cn, nc = np.asarray(cloud_normals)[safe], np.asarray(centre_normals)
        valid &= (cn[..., 0] * nc[:, None, 0] + cn[..., 1] * nc[:, None, 1] + cn[..., 2] * nc[:, None, 2]) > 0.0
    X = cloud[safe] - c[:, None, :]  # relative to the centre (better conditioned)
    normal, _ = _pca(X, (valid & (d <= normal_radius_m)).astype(np.float64))
    ring = valid & (d >= RING_INNER * radius_m)
    ring_normal, ring_rms = _pca(X, ring.astype(np.float64))
    # the ring points' angles around the centre, in the normal's tangent plane
    ref = np.where(np.abs(normal[:, 0:1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = ref - (ref * normal).sum(axis=1, keepdims=True) * normal
    e1 /= np.sqrt((e1 * e1).sum(axis=1, keepdims=True))
    e2 = np.cross(normal, e1)
    u1 = X[..., 0] * e1[:, None, 0] + X[..., 1] * e1[:, None, 1] + X[..., 2] * e1[:, None, 2]
    u2 = X[..., 0] * e2[:, None, 0] + X[..., 1] * e2[:, None, 1] + X[..., 2] * e2[:, None, 2]
    # the largest angular gap between consecutive ring points (the wrap-around included)
    ang = np.sort(np.where(ring, np.arctan2(u2, u1), np.inf), axis=1)
    n_ring = ring.sum(axis=1)
    with np.errstate(invalid='ignore'):  # inf - inf past the last ring point; no ring point at all
        gaps = np.diff(ang, axis=1)
        gaps[~np.isfinite(gaps)] = 0.0
        last = np.take_along_axis(ang, np.maximum(n_ring - 1, 0)[:, None], axis=1)[:, 0]
        wrap = np.where(n_ring > 0, ang[:, 0] + 2.0 * np.pi - last, 2.0 * np.pi)
    max_gap = np.maximum(gaps.max(axis=1, initial=0.0), wrap)
    surrounded = (max_gap <= np.radians(RING_MAX_GAP_DEG)) & (n_ring >= MIN_RING_POINTS)
    ring_noise = None
    if point_noise_var_m2 is not None:
        var = np.asarray(point_noise_var_m2, dtype=np.float64)[safe]
        ring_noise = np.where(ring, var, 0.0).sum(axis=1) / np.maximum(n_ring, 1)
    return LocalPlanarity(normal, ring_normal, ring_rms, surrounded, valid.sum(axis=1).astype(np.float64),
                          n_ring.astype(np.float64), ring_noise)


def fibonacci_sphere(n: int) -> np.ndarray:
    """n unit directions spread uniformly over the whole sphere."""
    i = np.arange(n, dtype=np.float64)
    z = 1.0 - (2.0 * i + 1.0) / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    az = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack([r * np.cos(az), r * np.sin(az), z], axis=1)


@dataclass(frozen=True)
class GraspabilityModel:
    """The target mesh's graspable surface (object frame), built once per mesh (``graspability_model``).

    points / normals / area_m2: the model's elements with graspable area (> 0); element_spacing_m: s;
    best_view_area_m2: A*, the largest graspable area within psi of one approach direction (512 directions over the
    sphere); samples / sample_tree: the dense samples (the fit check of a registration); resting_transforms /
    resting_probabilities / resting_heights_m: the drop model's stable poses (``core.stable_poses``) and the height
    of the object in each, for the registration.
    """

    points: np.ndarray
    normals: np.ndarray
    area_m2: np.ndarray
    element_spacing_m: float
    best_view_area_m2: float
    samples: np.ndarray
    sample_tree: cKDTree
    resting_transforms: np.ndarray
    resting_probabilities: np.ndarray
    resting_heights_m: np.ndarray
    mesh: trimesh.Trimesh


def _normal_radius(grasp: SuctionGraspParams) -> float:
    """The normal's neighbourhood: the grasp planner's ``normal_radius_m``, at least 1.5 x the point spacing."""
    return max(float(grasp.normal_radius_m), 1.5 * max(FINE_SPACING_M, MODEL_SAMPLE_SPACING_M))


def _build_model(mesh: trimesh.Trimesh, element_count: int, grasp: SuctionGraspParams) -> GraspabilityModel:
    area = float(mesh.area)
    count = int(np.clip(area / MODEL_SAMPLE_SPACING_M ** 2, *MODEL_SAMPLES))
    pts, nrm = _sample_surface(mesh, count, seed=0)
    tree = cKDTree(pts)
    cos_psi = np.cos(np.radians(grasp.max_normal_angle_deg))
    lp = local_planarity(pts, tree, pts, grasp.cup_diameter_m / 2.0, _normal_radius(grasp), nrm, nrm)
    planar = lp.seals(grasp) & (np.abs((lp.normal * nrm).sum(axis=1)) >= cos_psi)
    a_s = area / count
    s = float(np.sqrt(area / max(int(element_count), 1)))
    cls = np.argmax(nrm @ _CLASS_AXES.T, axis=1)
    key = cell_keys(pts, s) * 8 + cls
    uniq, inv = np.unique(key, return_inverse=True)
    inv = inv.reshape(-1)
    e = len(uniq)
    w = planar.astype(np.float64)
    garea = np.bincount(inv, weights=w * a_s, minlength=e)
    cnt = np.bincount(inv, weights=w, minlength=e)
    nsum = np.stack([np.bincount(inv, weights=w * nrm[:, i], minlength=e) for i in range(3)], axis=1)
    psum = np.stack([np.bincount(inv, weights=w * pts[:, i], minlength=e) for i in range(3)], axis=1)
    keep = garea > 0
    normals = nsum[keep] / np.maximum(np.linalg.norm(nsum[keep], axis=1, keepdims=True), 1e-12)
    points = psum[keep] / cnt[keep][:, None]
    dirs = fibonacci_sphere(512)
    aligned = (nrm[planar] @ dirs.T) >= cos_psi
    best = float(a_s * aligned.sum(axis=0).max()) if planar.any() else 0.0
    poses = stable_poses(mesh)
    Tp = np.asarray(poses.transforms, dtype=np.float64)
    heights = (np.einsum('pj,mj->pm', Tp[:, 2, :3], pts) + Tp[:, 2, 3:4]).max(axis=1)
    for arr in (points, normals, garea, pts):
        arr.setflags(write=False)
    return GraspabilityModel(points, normals, garea[keep], s, best, pts, tree, Tp, np.asarray(poses.probabilities),
                             heights, mesh)


_MODEL_CACHE: BoundedCache[GraspabilityModel] = BoundedCache(8)


def graspability_model(mesh: trimesh.Trimesh, element_count: int, grasp: SuctionGraspParams = SuctionGraspParams()
                       ) -> GraspabilityModel:
    """The mesh's ``GraspabilityModel``, cached per (mesh geometry, element count, the grasp planner's cup, planarity
    and psi) for the last 8 such keys (read-only: shared by every planner of the mesh)."""
    key = (mesh_digest(mesh), int(element_count), float(grasp.cup_diameter_m), float(grasp.normal_radius_m),
           float(grasp.planarity_scale_m), float(grasp.quality_threshold), float(grasp.max_normal_angle_deg))
    return _MODEL_CACHE.get(key, lambda: _build_model(mesh, element_count, grasp))


def gain_registrar(model: GraspabilityModel) -> TargetRegistrar:
    """The registrar of the model's mesh with ``GAIN_REGISTRATION`` (cached per mesh: ``registrar_for``)."""
    return registrar_for(model.mesh, GAIN_REGISTRATION)


def registration_poses(model: GraspabilityModel, points_world: np.ndarray) -> np.ndarray:
    """Indices of the stable poses to register over: those tall enough for the points (the registrar's own
    height test: 99th-percentile point height minus its ``height_tolerance_m``), all the poses of the
    ``REGISTRATION_POSES`` most probable distinct 'up' directions among them (a standing box is rare but tall: it
    must not be cut by probability alone)."""
    h = float(np.percentile(np.asarray(points_world)[:, 2], 99.0)) - GAIN_REGISTRATION.height_tolerance_m
    tall = np.flatnonzero(model.resting_heights_m >= h)
    if tall.size == 0:
        tall = np.array([int(np.argmax(model.resting_heights_m))])
    up = model.resting_transforms[:, 2, :3]
    order = tall[np.argsort(-model.resting_probabilities[tall], kind='stable')]
    groups: list[int] = []
    keep = []
    for i in order:
        if not any(float(up[i] @ up[g]) >= np.cos(np.radians(1.0)) for g in groups):
            if len(groups) >= REGISTRATION_POSES:
                continue
            groups.append(int(i))
        keep.append(int(i))
    return np.sort(np.asarray(keep, dtype=np.int64))


def register(model: GraspabilityModel, points_world: np.ndarray) -> Optional[TargetRegistration]:
    """The target's pose from its observed points (``REGISTRATION_POINTS`` of them, strided; no camera positions:
    the cheaper matching) over ``registration_poses``, or None with fewer than ``MIN_REGISTRATION_POINTS`` points.
    The registration's ``pose_index`` indexes ``model.resting_transforms``."""
    q = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    if len(q) < MIN_REGISTRATION_POINTS:
        return None
    q = q[:: max(1, int(np.ceil(len(q) / REGISTRATION_POINTS)))]
    idx = registration_poses(model, q)
    reg = gain_registrar(model).register(q, model.resting_transforms[idx], model.resting_probabilities[idx])
    return dataclasses.replace(reg, pose_index=int(idx[reg.pose_index]))


def registration_fits(model: GraspabilityModel, registration: TargetRegistration, points_world: np.ndarray,
                      tolerance_m: float = GAIN_REGISTRATION.inlier_distance_m) -> bool:
    """Whether the points (<= 400, strided) fit the model posed by the registration as well as the points it was
    registered on: a share within ``tolerance_m`` plus the sample spacing of at least ``FIT_INLIER_FRACTION``, or
    of the registration's own inlier fraction minus 0.1 when that is lower (noisy points). Then the planner keeps
    the registration."""
    q = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    if len(q) == 0:
        return True
    q = q[:: max(1, len(q) // 400)]
    T = registration.T_world_object
    d, _ = model.sample_tree.query((q - T[:3, 3]) @ T[:3, :3], k=1, workers=1)
    need = min(FIT_INLIER_FRACTION, float(registration.inlier_fraction) - 0.1)
    return float(np.mean(d <= tolerance_m + MODEL_SAMPLE_SPACING_M)) >= need


def point_noise_variance_m2(cloud: np.ndarray, cameras: np.ndarray, grasp: SuctionGraspParams
                            ) -> Optional[np.ndarray]:
    """(F,) each point's axial depth-noise variance (m^2) under the grasp planner's sensor model
    (``avplug_msgs_py.sensor_spec.axial_noise_sigma_m`` with its ``depth_noise_*`` fields) at the point's distance
    from its camera (the depth, to within the FOV's slant: at most ~1.2x, which errs towards more discount, as the
    grasp planner's cup-centre depth does for a tilted ring); 0 where the camera is unknown (NaN). None when the
    parameters have no noise model (an exact sensor: nothing to discount)."""
    if not grasp.has_noise_model:
        return None
    dist = np.linalg.norm(np.asarray(cameras, dtype=np.float64) - np.asarray(cloud, dtype=np.float64), axis=1)
    sigma = axial_noise_sigma_m(dist, grasp.depth_noise_base_m, grasp.depth_noise_quad_m_per_m2,
                                grasp.depth_noise_z0_m)
    return np.where(np.isfinite(dist), sigma, 0.0) ** 2


def observed_elements(cloud: np.ndarray, cameras: np.ndarray, tree: cKDTree, spacing_m: float,
                      grasp: SuctionGraspParams = SuctionGraspParams()) -> SurfaceElements:
    """The observed surface's graspable elements (module docstring): cloud (F, 3) the kept target points, cameras
    (F, 3) the camera position of each (NaN rows: unknown; their normals then point away from the cloud's centroid),
    tree: ``cKDTree(cloud)``, spacing_m: the element spacing s. With a noisy sensor in ``grasp`` (its
    ``depth_noise_base_m`` / ``depth_noise_quad_m_per_m2``, as the grasp planner is configured) the ring test
    discounts each point's axial noise at its distance from its camera (``point_noise_variance_m2``), as the grasp
    planner does: without it, a noisy sensor's rings (~1.1 mm of noise alone at 0.5 m, more than the 1 mm of
    q = 0.75) seldom seal, and the surface the planner has seen counts as ungraspable however flat it is."""
    cloud = np.asarray(cloud, dtype=np.float64).reshape(-1, 3)
    if len(cloud) == 0:
        return SurfaceElements.empty()
    r = grasp.cup_diameter_m / 2.0
    all_cams = np.asarray(cameras, dtype=np.float64).reshape(-1, 3)
    _, first, counts = np.unique(cell_keys(cloud, spacing_m), return_index=True, return_counts=True)
    x = cloud[first]
    lp = local_planarity(cloud, tree, x, r, _normal_radius(grasp),
                         point_noise_var_m2=point_noise_variance_m2(cloud, all_cams, grasp))
    n = lp.normal
    cams = all_cams[first]
    towards = np.where(np.isfinite(cams).all(axis=1)[:, None], cams - x, x - cloud.mean(axis=0))
    n = n * np.where((n * towards).sum(axis=1) < 0.0, -1.0, 1.0)[:, None]
    ok = lp.seals(grasp)
    area = counts * (np.pi * r * r) / np.maximum(lp.count, 1.0)
    m = int(ok.sum())
    return SurfaceElements(x[ok], n[ok], area[ok], np.ones(m), np.ones(m, dtype=bool))


def unseen_model_elements(model: GraspabilityModel, registration: TargetRegistration, cloud_tree: Optional[cKDTree],
                          confidence: float, min_height_m: float) -> SurfaceElements:
    """The registered model's elements farther than s / 2 from every observed point and at least ``min_height_m``
    above the support plane, with the given confidence (module docstring)."""
    if confidence <= 0.0 or len(model.points) == 0:
        return SurfaceElements.empty()
    T = registration.T_world_object
    x = model.points @ T[:3, :3].T + T[:3, 3]
    n = model.normals @ T[:3, :3].T
    keep = x[:, 2] >= min_height_m
    if cloud_tree is not None and cloud_tree.n > 0:
        d, _ = cloud_tree.query(x, k=1, distance_upper_bound=0.5 * model.element_spacing_m, workers=1)
        keep &= ~np.isfinite(d)
    m = int(keep.sum())
    return SurfaceElements(x[keep], n[keep], np.asarray(model.area_m2)[keep], np.full(m, float(confidence)),
                           np.zeros(m, dtype=bool))


def graspability(occ_map, positions: np.ndarray, look_at: np.ndarray, elements: SurfaceElements, psi_deg: float,
                 fov_half_angle_deg: float, unknown_prior: float, reference_area_m2: float, offset_m: float,
                 approach_check_m: float, max_rays: Optional[int] = None) -> GraspabilityResult:
    """G of each view (p, c) over the elements (module docstring): pairs within psi and the FOV cone, one raycast for
    all of them. ``max_rays``: at most this many pairs are cast (an even stride, each kept pair standing for the
    dropped ones next to it); None: all."""
    P = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    C = np.asarray(look_at, dtype=np.float64).reshape(-1, 3)
    n_views = P.shape[0]
    zeros = np.zeros(n_views)
    if n_views == 0 or len(elements) == 0:
        return GraspabilityResult(zeros, zeros.copy(), zeros.copy(), 0)
    axis = C - P
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    nrm = elements.normals
    # n . axis written out (a size-3 matmul goes to a threaded BLAS, which is slow on a loaded machine)
    cos_axis = (axis[:, 0:1] * nrm[None, :, 0] + axis[:, 1:2] * nrm[None, :, 1] + axis[:, 2:3] * nrm[None, :, 2])
    iv, ie = np.nonzero(cos_axis <= -np.cos(np.radians(psi_deg)))
    if len(iv):
        d = elements.points[ie] - P[iv]
        dist = np.linalg.norm(d, axis=1)
        along = (d * axis[iv]).sum(axis=1)
        ok = (along >= np.cos(np.radians(fov_half_angle_deg)) * dist) & (dist > offset_m + 1e-6)
        iv, ie, d, dist = iv[ok], ie[ok], d[ok], dist[ok]
    if len(iv) == 0:
        return GraspabilityResult(zeros, zeros.copy(), zeros.copy(), 0)
    weight = np.ones(len(iv))
    if max_rays is not None and len(iv) > max_rays:
        pick = np.linspace(0, len(iv) - 1, int(max_rays)).astype(np.int64)
        weight = np.full(len(pick), len(iv) / len(pick))
        iv, ie, d, dist = iv[pick], ie[pick], d[pick], dist[pick]
    # the line of sight depends on the camera position only, not on c: one ray per distinct (p, element) pair (the
    # outward and target views share the patch points of V)
    _, pos_id = np.unique(P, axis=0, return_inverse=True)
    _, first, inv = np.unique(pos_id.reshape(-1)[iv] * len(elements) + ie, return_index=True, return_inverse=True)
    u = -d[first] / dist[first, None]  # from the element towards the camera
    res = occ_map.raycast(elements.points[ie[first]] + u * offset_m, u, dist[first] - offset_m)
    hit = np.asarray(res.hit, dtype=bool)
    unknown_near = np.asarray(res.first_unknown_distance_m) < max(approach_check_m - offset_m, 0.0)
    hit, unknown_near = hit[inv.reshape(-1)], unknown_near[inv.reshape(-1)]
    f = np.where(hit, 0.0, np.where(unknown_near, float(unknown_prior), 1.0))
    a = elements.area_m2[ie] * weight
    expected, potential = a * elements.confidence[ie] * f, a * ~hit
    a_exp = np.bincount(iv, weights=expected, minlength=n_views)
    a_pot = np.bincount(iv, weights=potential, minlength=n_views)
    gain = a_exp / np.maximum(a_pot, max(float(reference_area_m2), 1e-12))
    return GraspabilityResult(np.clip(gain, 0.0, 1.0), a_exp, a_pot, int(len(first)),
                              GraspabilityPairs(iv, ie, expected, potential))


@dataclass(frozen=True)
class ToolSweeps:
    """The tool test of G (the view planner's ``graspability_tool_check``): the grasp planner's approach sweep
    (``suction_grasp.MapSweeps``, its 'approach_blocked_occupied' test) of each counted (view, element) pair,
    against the map's occupied voxels (world frame, metres).

    The grasp planner approaches a contact along its ring plane's normal, which lies within psi of the optical
    axis, with the tool axis on that line and the tool's +x the camera's +x made perpendicular to it, swept from
    the camera's depth of the contact, less the lip's lead over the camera, to the contact. For element j seen
    from view v that is: tool axis z = -n_j, x = v's image x made perpendicular, swept back along -z by
    (x_j - p_v) . z - ``lip_ahead_of_camera_m``. An occupied voxel blocks when its centre lies in the gripper
    shrunk by ``map_margin_m`` + half a voxel edge and farther than the contact patch radius + half a voxel
    diagonal from the contact, as in the grasp planner's test of the voxels its current cloud checks. Why: the
    line of sight alone let G promise grasps whose 63 mm flange or 100 mm camera body then met a neighbour beside
    the target (docs/MEASUREMENTS.md, issue 14: 99 % of the mug's blocked counter grasps). Unknown voxels keep the
    line-of-sight prior (``graspability``); the lift and the workcell are not tested."""

    blocks: PointBlocks
    gripper: GripperModel
    grow_m: float
    exclude_radius_m: float

    @staticmethod
    def build(occ_map, elements: SurfaceElements, grasp: SuctionGraspParams, reach_m: float) -> 'ToolSweeps':
        """The occupied voxels within ``reach_m`` of the elements' bounding box (along every axis)."""
        res = float(occ_map.resolution_m)
        corner = np.asarray(occ_map.origin_m, dtype=np.float64)
        states = occ_map.to_states()
        lo = elements.points.min(axis=0) - reach_m
        hi = elements.points.max(axis=0) + reach_m
        i0 = np.clip(np.floor((lo - corner) / res).astype(int), 0, states.shape)
        i1 = np.clip(np.ceil((hi - corner) / res).astype(int), 0, states.shape)
        idx = np.argwhere(states[i0[0]:i1[0], i0[1]:i1[1], i0[2]:i1[2]] == OCCUPIED)
        # 4-voxel blocks: the table's voxels alone are thousands, and most of them are culled with their block
        blocks = PointBlocks.from_voxel_indices(idx, corner + i0 * res, res, block_voxels=4)
        return ToolSweeps(blocks, grasp.gripper, -(float(grasp.map_margin_m) + 0.5 * res),
                          float(grasp.contact_patch_radius_m) + 0.5 * np.sqrt(3.0) * res)

    def blocked(self, position: np.ndarray, look_at: np.ndarray, contacts: np.ndarray,
                normals: np.ndarray) -> np.ndarray:
        """(K,) bool: the approach to each contact (K, 3) with outward normal (K, 3) from the view (p, c) touches an
        occupied voxel."""
        # the grasp planner's tool frames: z into the surface, x the camera's (normals within psi of the axis: never
        # parallel to it)
        Rs = tool_axes(-np.asarray(normals, dtype=np.float64).reshape(-1, 3), look_at_pose(position, look_at)[:3, 0])
        lengths = ((contacts - np.asarray(position, dtype=np.float64)) * Rs[:, :, 2]).sum(axis=1) \
            - self.gripper.lip_ahead_of_camera_m
        return self.gripper.approaches_touch(self.blocks, contacts, Rs, lengths, self.exclude_radius_m, self.grow_m)


def tool_checked_gain(result: GraspabilityResult, view: int, position: np.ndarray, look_at: np.ndarray,
                      elements: SurfaceElements, tool: ToolSweeps, reference_area_m2: float,
                      max_pairs: int) -> float:
    """G of one view with its pairs' tool sweeps tested (``ToolSweeps``): a pair whose approach touches an
    occupied voxel drops out of A_exp and A_pot, as one whose line of sight is blocked does. At most
    ``max_pairs`` of the view's pairs are tested (an even stride over them, each standing for its share)."""
    pairs = result.pairs
    if pairs is None:
        return float(result.gain[view])
    sel = np.flatnonzero((pairs.view == view) & (pairs.potential_m2 > 0.0))
    if len(sel) == 0:
        return float(result.gain[view])
    if len(sel) > max_pairs:
        sel = sel[np.linspace(0, len(sel) - 1, int(max_pairs)).astype(np.int64)]
    ie = pairs.element[sel]
    blocked = tool.blocked(position, look_at, elements.points[ie], elements.normals[ie])
    if not blocked.any():
        return float(result.gain[view])
    # the tested pairs stand for all of the view's pairs: their blocked share of each area is removed
    exp_t, pot_t = pairs.expected_m2[sel], pairs.potential_m2[sel]
    a_exp = result.expected_area_m2[view] * (1.0 - exp_t[blocked].sum() / max(exp_t.sum(), 1e-18))
    a_pot = result.potential_area_m2[view] * (1.0 - pot_t[blocked].sum() / pot_t.sum())
    return float(np.clip(a_exp / max(a_pot, float(reference_area_m2), 1e-12), 0.0, 1.0))


def _turned_six_ways(v: np.ndarray, angle_deg: float) -> np.ndarray:
    """(..., 6, 3): the unit vectors ``v`` (..., 3) turned by ``angle_deg`` six ways, 60 deg apart around each,
    the first towards +z (a horizontal ``v``'s tangent; a vertical one's towards +x)."""
    up = np.array([0.0, 0.0, 1.0])
    e1 = up - v[..., 2:3] * v
    flat = np.linalg.norm(e1, axis=-1) < 1e-6  # v vertical: any tangent
    e1[flat] = np.array([1.0, 0.0, 0.0]) - v[flat][:, 0:1] * v[flat]
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = np.cross(v, e1)
    t = np.radians(angle_deg)
    az = np.radians(np.arange(6) * 60.0)
    return (np.cos(t) * v[..., None, :] + np.sin(t) * (np.cos(az)[:, None] * e1[..., None, :]
                                                       + np.sin(az)[:, None] * e2[..., None, :]))


def grasp_view_candidates(sphere, elements: SurfaceElements, num_anchors: int, tilt_deg: float,
                          plane_z_m: float = 0.0, off_axis_deg: float = 0.0
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Views aimed at elements along their normals (module docstring): (positions N x 3 on V, look-at points N x 3
    on the worksurface, anchor element index N). ``off_axis_deg`` > 0 adds, per anchor and axis, six views whose
    camera sits ``off_axis_deg`` around the axis line (the axis kept parallel, the anchor off the image centre)."""
    empty = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=np.int64))
    m = len(elements)
    if m == 0 or num_anchors < 1:
        return empty
    X, Nrm = elements.points, elements.normals
    # farthest-point order from the element of largest w a: anchors spread over every face
    first = int(np.argmax(elements.area_m2 * elements.confidence))
    anchors = [first]
    dmin = np.linalg.norm(X - X[first], axis=1)
    for _ in range(min(num_anchors, m) - 1):
        nxt = int(np.argmax(dmin))
        if dmin[nxt] <= 0.0:
            break
        anchors.append(nxt)
        dmin = np.minimum(dmin, np.linalg.norm(X - X[nxt], axis=1))
    A = np.asarray(anchors, dtype=np.int64)
    x, n = X[A], Nrm[A]
    U = np.concatenate([n[:, None, :], _turned_six_ways(n, tilt_deg)], axis=1)  # K x 7 x 3: anchor -> camera
    # W: where the camera sits, seen from the anchor; the axis is -U either way
    W = U[:, :, None, :]
    if off_axis_deg > 0.0:
        W = np.concatenate([W, _turned_six_ways(U, off_axis_deg)], axis=2)  # K x 7 x 7 x 3
    xx = np.broadcast_to(x[:, None, None, :], W.shape)
    Ub = np.broadcast_to(U[:, :, None, :], W.shape)
    b = (xx * W).sum(axis=3)
    disc = b * b - ((xx * xx).sum(axis=3) - sphere.radius_m ** 2)
    s = -b + np.sqrt(np.maximum(disc, 0.0))
    Pv = xx + W * s[..., None]
    anchor = np.broadcast_to(A[:, None, None], W.shape[:3])
    on_line = np.zeros(W.shape[:3], dtype=bool)
    on_line[:, :, 0] = True
    Pv, xx, Ub, anchor = Pv.reshape(-1, 3), xx.reshape(-1, 3), Ub.reshape(-1, 3), anchor.reshape(-1)
    on_line = on_line.reshape(-1)
    ok = (disc.reshape(-1) > 0) & (Pv[:, 2] > xx[:, 2] + 1e-3) & (Ub[:, 2] > 1e-6)
    with np.errstate(divide='ignore', invalid='ignore'):
        # the axis -u from p down to the support plane: through the anchor for a camera on its line (computed as
        # the line p -> x), parallel to it for an off-axis camera
        k_line = (Pv[:, 2] - plane_z_m) / (Pv[:, 2] - xx[:, 2])
        k_off = (Pv[:, 2] - plane_z_m) / Ub[:, 2]
        Cv = np.where(on_line[:, None], Pv + (xx - Pv) * k_line[:, None], Pv - Ub * k_off[:, None])
    Cv[:, 2] = plane_z_m
    ok &= np.isfinite(Cv).all(axis=1)
    ok &= sphere.contains(Pv) & sphere.on_worksurface(Cv[:, :2])
    return Pv[ok], Cv[ok], anchor[ok]
