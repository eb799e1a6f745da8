"""Dex-Net 3.0 suction grasp oracle for the simulator (seed §3: "To decide whether the target object is graspable from
the current state we use a grasp planner based on Dex-Net 3.0 as an oracle. Dex-Net 3.0 pre-computes suction grasps and
associates quasi-static wrench-resistance quality metrics to a target object mesh, then matches these to
pre-computation results at evaluation time."). ROS-free: numpy, open3d, trimesh.

References (cited below as [DN3] and [DN3-S]):
  [DN3]   J. Mahler, M. Matl, X. Liu, A. Li, D. Gealy, K. Goldberg, "Dex-Net 3.0: Computing Robust Vacuum Suction
          Grasp Targets in Point Clouds using a New Analytic Model and Deep Learning", ICRA 2018
          (berkeleyautomation.github.io/dex-net, docs/dexnet_icra2018_final.pdf).
  [DN3-S] its supplementary file (same site, docs/dexnet_icra2018_supplement.pdf).
Only the paper's model is reproduced here; the public dex-net code has no suction model, so this is our own
implementation of the equations.

Frames and units: metres, newtons, kilograms, radians unless a name says ``_deg``. Grasps live in the target's
*object frame* (the mesh's frame; z up when the object rests in its canonical pose, see ``sim_bridge.objects``). An
*approach* is a unit vector along which the cup moves, pointing INTO the surface (the inward surface normal for the
precomputed grasps), as ``SuctionGrasp.approach_world``. Gravity enters as a unit direction in the object frame
(``REST_GRAVITY_OBJ`` = (0, 0, -1) for the canonical rest pose).

Precomputation (``precompute_grasps``; ``oracle_grasps`` adds the memory + disk cache):
1. **Contacts**: ``num_contacts`` points drawn area-uniformly on the mesh surface (a ``numpy.random.Generator``),
   approach = inward face normal ([DN3] §V, [DN3-S] §VI-A: "a uniform distribution over points samples on the object
   surface, with the approach direction defined by the inward-facing surface normal").
2. **Seal** ([DN3] §IV-A, [DN3-S] §III: the quasi-static spring model C(n, r, h)): the cup is a right pyramid of
   height h over a regular n-gon of circumradius r (the cup radius). Its base vertices are projected along the approach
   onto the mesh (rays cast from far behind the contact, so any part of the object in the cup's way is met first);
   each perimeter spring lies on the surface path between its two vertices (the intersection of the mesh with the
   prism side face, sampled by ``ring_subsamples`` rays); the apex sits on the approach line, h behind the mean depth
   of the base vertices but never beyond the contact ([DN3-S] §III: t* = min(mean((v_i - p).v) - h, 0)). A seal forms
   iff (checked in this order; ``SEAL_CODES``): the approach ray meets the surface at the contact ('blocked' if not),
   every ring ray meets the surface ('gap'), every perimeter, flexion (v_i-v_{i+2}) and cone (v_i-apex) spring changes
   its length by at most ``spring_strain_limit`` = 10 % ('strain'), no surface inside the ring lies in front of the
   cone faces ('cone_collision'), and the surface inside the ring has no hole ('hole': an interior ray meets nothing
   within ``hole_depth_m`` beyond the deepest base vertex). A flat face passes; an edge, a corner, or a 5 mm-radius
   sphere (the ring misses it) fail.
3. **Wrench resistance** ([DN3] §IV-B, [DN3-S] §IV): the suction ring contact model. A single suction contact spans
   the whole 6-D wrench space (actuated normal force f_z, friction f_x, f_y, torsion tau_z, elastic restoring torques
   tau_x, tau_y, plus the constant vacuum pull V), so the contact wrench that balances an external wrench w is unique,
   -w in the contact frame, and the QP of [DN3-S] §IV-A reduces to checking the linear constraint set of [DN3] §IV-B
   on it (vectorized, no solver):
       f_N = f_z + V >= 0 (f_z >= -V);  sqrt(3)|f_x| <= mu f_N;  sqrt(3)|f_y| <= mu f_N;  sqrt(3)|tau_z| <= r gamma f_N;
       sqrt(2)|tau_x| <= pi r kappa;  sqrt(2)|tau_y| <= pi r kappa.
   Contact frame: z = approach, x = unit(approach x e) with e the object-frame axis least aligned with the approach,
   y = z x x (deterministic; [DN3-S] §III draws a random rotation about the approach). External wrench: gravity
   m g along the gravity direction at the centre of mass, plus noise ([DN3-S] §VI-A).
4. **Robust quality** ([DN3] §IV-C, Definition 3: robust wrench resistance = P(resist | perturbations of object pose,
   gripper pose, friction and disturbing wrench), estimated as the mean over J samples): for each of
   ``num_perturbations`` samples the suction target point and approach are perturbed, the object pose is perturbed
   (rotation about the nominal contact plus a translation, expressed by moving the grasp and gravity into the
   perturbed object frame), the cup is re-projected along the perturbed approach onto the mesh (a sample whose
   contact moves more than a cup radius along the approach from the perturbed target point fails: the cup meets
   another surface than the planned one), the centre of mass, friction coefficient and gravity wrench are perturbed,
   and wrench resistance is tested.
   q = fraction of samples that resist; q = 0 where the nominal grasp forms no seal ([DN3] §V: "R = 1 if a seal is
   formed and robust wrench resistance ... is above a threshold"). A grasp is taken when q >= ``quality_threshold``.
   The samples are stored, so ``robust_quality`` recomputes q for another gravity direction without ray casting.

Evaluation-time matching (``match_grasps``, pure numpy): the precomputed grasps are posed with T_world_object; a grasp
is *available* when its contact is visible in the rendered depth image (in front of the camera, inside the image,
rendered depth at its pixel within ``visibility_tolerance_m`` of its camera-frame z: not occluded), its approach is
within psi = ``max_approach_angle_deg`` of the optical axis, it seals and its quality for the current gravity
direction (``robust_quality``, recomputed when the object's gravity direction differs from the precomputed one by
more than ``requalify_tolerance_deg``) reaches the threshold. ``OracleMatch`` lists the available grasps best-first
(quality, then the angle to the optical axis); the caller checks the tool path against the true scene in that order
(collision-freeness is not this module's job).

Cache (``OracleCache``): in memory and on disk, one ``.npz`` per key = hash(mesh vertices and faces, mass, centre of
mass, the precomputation fields of ``OracleParams``, seed, format version), in ``$AVPLUG_CACHE_DIR/oracle`` (default
``~/.cache/avplug/oracle``; ``mesh_cache.cache_folder``). Files are written atomically (temporary file +
``os.replace``); a file that does not load, or whose key, shapes, dtypes or values do not check out, is recomputed
and rewritten, never trusted.

Deviations from the paper, all ours (see ``OracleParams``): kappa (the paper's 0.005 cannot be read in SI units);
h, n, J, the hole depth and the number of contacts are not published (grid-searched, [DN3] §V) and are chosen here;
the supplement's perturbation "N(0_3, s I_3)" values are read as per-axis standard deviations; the object rotation's
pivot (the contact) is ours; the threshold is the seed's 0.75, not the paper's label threshold 0.5; the seal is
tested on the nominal grasp (as [DN3] §V labels grasps: a seal, and robust wrench resistance above a threshold;
[DN3] §IV-C also names seal formation among the perturbed quantities), robustness on the wrench.
"""
from __future__ import annotations

import dataclasses
import hashlib
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Union

import numpy as np
import trimesh

from avplug_msgs_py.camera_model import CameraIntrinsics
from avplug_nodes import shutdown
from avplug_nodes.core.mesh_cache import cache_folder, mesh_digest, write_npz_atomic
from avplug_nodes.core.types import SuctionGrasp
from sim_bridge.open3d_import import o3d

LOG = logging.getLogger(__name__)

REST_GRAVITY_OBJ = np.array([0.0, 0.0, -1.0])  # gravity in the object frame of the canonical rest pose (z up)
WORLD_GRAVITY = np.array([0.0, 0.0, -1.0])  # world frame: z up
CACHE_FORMAT_VERSION = 2
REST_GRAVITY_OBJ.setflags(write=False)
WORLD_GRAVITY.setflags(write=False)

# seal outcome per grasp (OracleGrasps.seal_code / SealResult.code): index into SEAL_CODES, checked in this order
SEAL_CODES = ('ok', 'blocked', 'gap', 'strain', 'cone_collision', 'hole')


@dataclass(frozen=True)
class OracleParams:
    """Every constant of the oracle, with where it comes from ([DN3] = the ICRA 2018 paper, [DN3-S] = its supplement).

    Precomputation fields (they enter the cache key, ``precompute_fields``) come first; the evaluation-time fields
    (psi, visibility tolerance, quality threshold, re-qualification tolerance) and ``raycast_threads`` do not change
    the precomputed arrays."""

    # --- seal: the quasi-static spring model C(n, r, h) ([DN3] §IV-A, [DN3-S] §III) ---
    cup_diameter_m: float = 0.015
    """2r. [DN3] §VII-B: "a 15mm diameter silicone single-bellow suction cup"; the Dex-Net 3.0 dataset README: "The
    suction cup diameter was 15mm" (FACTS.md). The ring radius r of the contact model ([DN3] §IV-B) is the same."""
    cup_height_m: float = 0.025
    """h, the height of C's pyramid. [DN3] §V: set by grid search, value not published. Ours: the cup length of the
    project's ``GripperModel`` (25 mm), so the oracle's cup is the simulated tool's cup."""
    ring_vertices: int = 16
    """n, base vertices of C ([DN3] §IV-A). [DN3] §V: grid-searched, value not published; [DN3-S] §III: the result
    is insensitive to the cup's rotation "as long as n is chosen sufficiently large". Ours: 16 (springs of 2.9 mm)."""
    ring_subsamples: int = 4
    """Rays per perimeter spring. Ours: [DN3-S] §III lays each perimeter spring along the intersection of the mesh
    with a side face of the prism over C's base; 4 samples per 2.9 mm spring resolve gaps and grooves of ~0.7 mm."""
    spring_strain_limit: float = 0.10
    """E, the per-spring energy threshold, as a length change. [DN3-S] §III: "we use a per-spring threshold of a 10%
    change in length"."""
    contact_tolerance_m: float = 0.001
    """How far the approach ray's first hit may lie from the nominal contact before the approach counts as blocked.
    Ours (sampled contacts lie on the surface; 1 mm absorbs float32 ray casting)."""
    hole_depth_m: float = 0.02
    """A ray inside the ring that meets no surface within this depth beyond the deepest base vertex marks a hole
    ([DN3] §IV-A: "the surface of M has no holes within the contact ring"). The depth is ours: 20 mm, deeper than any
    dimple a 15 mm cup would bridge."""
    # --- wrench resistance: the suction ring contact model ([DN3] §IV-B, [DN3-S] §IV-B) ---
    vacuum_force_n: float = 250.0
    """V. [DN3-S] §IV-B.4: "In this paper we set V = 250N". A value fitted by grid search ([DN3] §V), not the
    physical pull of a 15 mm cup (about 10 N at -60 kPa; the YuMi's payload was 0.9 kg, [DN3] §VII-B)."""
    friction_coef: float = 0.5
    """mu, nominal. [DN3-S] §VI-A: p(mu) = N(0.5, 0.1) truncated to [0, 1]; 0.5 is its mean."""
    friction_std: float = 0.1
    """Standard deviation of mu in the perturbed samples. [DN3-S] §VI-A: N(0.5, 0.1) truncated to [0, 1]."""
    torsional_friction_coef: float = 0.5
    """gamma in sqrt(3)|tau_z| <= r gamma f_N. [DN3] §IV-B / [DN3-S] §IV-B.1 bound torsion by r mu f_N, i.e. gamma =
    mu; kept separate so it can be varied; each sample scales it with its own mu (gamma_j = gamma mu_j / mu)."""
    elastic_limit_n: float = 250.0 / (2.0 * math.pi)
    """kappa in sqrt(2)|tau_x|, sqrt(2)|tau_y| <= pi r kappa ([DN3] §IV-B, "Material"; [DN3-S] §IV-B.2: the bound on
    the amplitude of the ring's linear pressure distribution p(theta) = p0 + px cos + py sin, force per radian). The
    paper sets kappa = 0.005 ([DN3-S] §IV-B.4) in units its implementation does not state: read in SI it caps the
    tangent torques of our 15 mm ring at 8e-5 N m, which no grasp whose axis misses the centre of mass by more than
    0.1 mm (0.1 kg object) survives, contradicting the paper's own results. Ours: kappa = V / (2 pi) = 39.8 N/rad,
    the amplitude at which the vacuum-preloaded ring (f_z = 0, p0 = V / 2 pi, [DN3-S] §IV-B.3) starts to lift off on
    one side (p(theta) < 0): pi r kappa = r V / 2 = 0.94 N m."""
    gravity_mps2: float = 9.81
    """Gravity (m/s^2); the external wrench is m g along the gravity direction at the centre of mass ([DN3] §V,
    [DN3-S] §VI-A)."""
    # --- robust wrench resistance ([DN3] §IV-C Definition 3, [DN3-S] §VI-A) ---
    num_contacts: int = 1000
    """Contacts sampled per mesh. [DN3-S] §VI-B precomputes "the set of grasps for every 3D object model" (count not
    published). Ours: 1000 (one per 0.16 cm^2 on the A19 bulb)."""
    num_perturbations: int = 100
    """J, samples per grasp. [DN3] §IV-C: "taking J samples" (J not published). Ours: 100, q to +-0.04 (1 sigma) at
    q = 0.75."""
    grasp_translation_std_m: float = 0.001
    """Suction target point noise per axis. [DN3-S] §VI-A: "perturbed by zero-mean Gaussian noise N(0_3, 0.001 I_3)";
    read as a standard deviation in metres (as a variance it would be 32 mm, twice the cup)."""
    grasp_rotation_std_rad: float = 0.1
    """Approach noise, rotation vector per axis. [DN3-S] §VI-A: "Lie algebra coordinates N(0_3, 0.1 I_3)" (read as
    a standard deviation)."""
    object_translation_std_m: float = 0.001
    """Object pose translation noise per axis. [DN3-S] §VI-A: "translational component N(0_3, 0.001 I_3)" (std)."""
    object_rotation_std_rad: float = 0.1
    """Object pose rotation noise per axis. [DN3-S] §VI-A: "rotational component N(0_3, 0.1 I_3)" (std). The pivot
    is ours (the paper does not name one): the nominal contact, so the rotation tilts the surface under the cup and
    gravity without also sliding a contact far from the object's origin by centimetres (0.1 rad at 0.2 m = 20 mm);
    translations are perturbed separately."""
    com_std_m: float = 0.0025
    """Centre-of-mass noise per axis. [DN3-S] §VI-A: "N(0_3, 0.0025 I_3)" (std)."""
    wrench_std_n_per_kg: float = 0.01
    """Noise on the gravity force per axis, per kg of mass. [DN3-S] §VI-A: "zero-mean Gaussian noise N(0_3, 0.01 I_3)
    assuming a mass of 1.0kg" (std, scaled with the real mass here)."""
    # --- evaluation time (not in the cache key) ---
    quality_threshold: float = 0.75
    """A grasp is taken when q >= this. The seed's simulation experiments (§4): "a grasp with a high quality value
    (q >= 0.75)" (0.8 on the physical robot). [DN3-S] §VI-B thresholds its labels at 0.5."""
    max_approach_angle_deg: float = 15.0
    """psi: the approach must lie within this angle of the camera's optical axis. The seed (§3): "In experiments we
    set psi = 15 deg"."""
    visibility_tolerance_m: float = 0.005
    """Rendered depth at the contact's pixel minus the contact's camera-frame z, absolute, for a visible contact.
    Ours: 5 mm (a 15 deg slope across a 1.1 mm pixel at 0.6 m adds 0.3 mm; occluders are further in front)."""
    requalify_tolerance_deg: float = 1.0
    """Re-run ``robust_quality`` when the current gravity direction (object frame) differs from the precomputed one
    by more than this. Ours: a 1 deg tilt moves the gravity torque by at most sin(1 deg) = 1.7 % of m g times the
    centre of mass's distance from the contact."""
    raycast_threads: int = 1
    """open3d ray casting threads (0 = all cores). Ours: 1, the machine is shared; not a model constant."""

    _EVALUATION_FIELDS = ('quality_threshold', 'max_approach_angle_deg', 'visibility_tolerance_m',
                          'requalify_tolerance_deg', 'raycast_threads')

    def __post_init__(self):
        positive = ('cup_diameter_m', 'cup_height_m', 'spring_strain_limit', 'contact_tolerance_m', 'hole_depth_m',
                    'vacuum_force_n', 'friction_coef', 'gravity_mps2', 'max_approach_angle_deg',
                    'visibility_tolerance_m')
        bad = [name for name in positive if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0)]
        bad += [name for name in ('friction_std', 'torsional_friction_coef', 'elastic_limit_n',
                                  'grasp_translation_std_m', 'grasp_rotation_std_rad', 'object_translation_std_m',
                                  'object_rotation_std_rad', 'com_std_m', 'wrench_std_n_per_kg',
                                  'requalify_tolerance_deg', 'raycast_threads')
                if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0)]
        if self.ring_vertices < 3 or self.ring_subsamples < 1 or self.num_contacts < 1 or self.num_perturbations < 1:
            bad.append('ring_vertices >= 3, ring_subsamples >= 1, num_contacts >= 1, num_perturbations >= 1')
        if not 0.0 <= self.quality_threshold <= 1.0:
            bad.append('quality_threshold in [0, 1]')
        if bad:
            raise ValueError(f'invalid OracleParams: {", ".join(bad)}')

    @property
    def cup_radius_m(self) -> float:
        return self.cup_diameter_m / 2.0

    def precompute_fields(self) -> tuple:
        """(name, value) of every field that changes the precomputed arrays (the cache key's part)."""
        return tuple((f.name, getattr(self, f.name)) for f in dataclasses.fields(self)
                     if f.name not in self._EVALUATION_FIELDS)

    def precompute_digest(self) -> str:
        """Short hash of ``precompute_fields`` (stored with the grasps, checked when they are re-evaluated)."""
        return hashlib.blake2b(repr(self.precompute_fields()).encode(), digest_size=8).hexdigest()


# ----------------------------------------------------------------------------------------------------------------
# results
# ----------------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SealResult:
    """Seal test of N grasps: ok (N,) bool, code (N,) int8 index into ``SEAL_CODES``, max_strain (N,) the largest
    relative length change of any spring (inf where a ring ray missed or the approach is blocked)."""

    ok: np.ndarray
    code: np.ndarray
    max_strain: np.ndarray

    def reason(self, i: int) -> str:
        return SEAL_CODES[int(self.code[i])]


@dataclass(frozen=True)
class OracleGrasps:
    """Precomputed suction grasps of one target (object frame; arrays read-only).

    contacts_obj (N,3) / approaches_obj (N,3, unit, INTO the surface); seal_ok (N,) bool, seal_code (N,) int8
    (``SEAL_CODES``); quality (N,) float64 in [0, 1], 0 where no seal, for ``gravity_obj``; mass_kg, com_obj (3,).
    The perturbation samples (J per grasp) that ``robust_quality`` re-evaluates for another gravity direction:
    sample_contacts / sample_approaches (N,J,3) float32 (perturbed grasp, re-projected, in the object frame),
    sample_valid (N,J) bool (the re-projection met the surface near the perturbed target point), sample_rotvec (N,J,3)
    float32 (object rotation, rotation vector: turns gravity into the perturbed object frame), sample_com_offset
    (N,J,3) float32 (metres), sample_mu (N,J) float32, sample_force_noise (N,J,3) float32 (newtons).
    params_digest: the precomputation's ``OracleParams.precompute_digest()``; key: the cache key ('' if not
    cached)."""

    contacts_obj: np.ndarray
    approaches_obj: np.ndarray
    seal_ok: np.ndarray
    seal_code: np.ndarray
    quality: np.ndarray
    gravity_obj: np.ndarray
    mass_kg: float
    com_obj: np.ndarray
    sample_contacts: np.ndarray
    sample_approaches: np.ndarray
    sample_valid: np.ndarray
    sample_rotvec: np.ndarray
    sample_com_offset: np.ndarray
    sample_mu: np.ndarray
    sample_force_noise: np.ndarray
    params_digest: str = ''
    key: str = ''

    ARRAY_FIELDS = ('contacts_obj', 'approaches_obj', 'seal_ok', 'seal_code', 'quality', 'gravity_obj', 'com_obj',
                    'sample_contacts', 'sample_approaches', 'sample_valid', 'sample_rotvec', 'sample_com_offset',
                    'sample_mu', 'sample_force_noise')

    def __post_init__(self):
        for name in self.ARRAY_FIELDS:
            arr = np.array(getattr(self, name))  # a private copy, then frozen
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return int(self.contacts_obj.shape[0])

    def robust_mask(self, threshold: float) -> np.ndarray:
        """(N,) bool: seals and quality >= threshold (for the precomputed gravity direction)."""
        return self.seal_ok & (self.quality >= threshold)

    def check_params(self, params: OracleParams) -> None:
        """Raise ValueError if ``params`` differ from the precomputation's in a precomputation field."""
        if self.params_digest != params.precompute_digest():
            raise ValueError('OracleParams differ from the ones these grasps were precomputed with '
                             '(only the evaluation-time fields may change)')


@dataclass(frozen=True)
class OracleMatch:
    """Precomputed grasps matched to one rendered view (``match_grasps``).

    Per grasp (N,): visible, aligned (approach within psi of the optical axis), robust (seal and quality >=
    threshold for the current gravity), available = all three; quality (current gravity) and approach_angle_deg.
    Best-first lists of the available grasps (K,): order (indices into the precomputed arrays), contacts_world (K,3),
    approaches_world (K,3, unit, into the surface), qualities (K,). gravity_obj: the current gravity direction in the
    object frame; requalified: whether quality was recomputed for it (else the precomputed quality was used)."""

    visible: np.ndarray
    aligned: np.ndarray
    robust: np.ndarray
    available: np.ndarray
    quality: np.ndarray
    approach_angle_deg: np.ndarray
    order: np.ndarray
    contacts_world: np.ndarray
    approaches_world: np.ndarray
    qualities: np.ndarray
    gravity_obj: np.ndarray
    requalified: bool

    @property
    def graspable(self) -> bool:
        """At least one grasp is available (before the caller's collision check)."""
        return bool(self.order.size)

    def suction_grasps(self) -> list[SuctionGrasp]:
        """The available grasps best-first as ``SuctionGrasp`` (world frame) for the caller's collision check."""
        return [SuctionGrasp(self.contacts_world[k].copy(), self.approaches_world[k].copy(), float(self.qualities[k]),
                             True, float(self.approach_angle_deg[i])) for k, i in enumerate(self.order)]


# ----------------------------------------------------------------------------------------------------------------
# geometry helpers
# ----------------------------------------------------------------------------------------------------------------

def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    if not np.all(np.isfinite(n)) or np.any(n < 1e-12):
        raise ValueError('direction vectors must be finite and non-zero')
    return v / n


def rotate(rotvec: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` (...,3) by rotation vectors ``rotvec`` (...,3, axis * angle in radians; broadcast)
    with Rodrigues' formula; float64 out."""
    w = np.asarray(rotvec, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    theta = np.linalg.norm(w, axis=-1, keepdims=True)
    safe = np.where(theta > 1e-12, theta, 1.0)
    k = w / safe
    cos, sin = np.cos(theta), np.sin(theta)
    kv = np.sum(k * v, axis=-1, keepdims=True)
    out = v * cos + np.cross(k, v) * sin + k * kv * (1.0 - cos)
    return np.where(theta > 1e-12, out, v + np.cross(w, v))


def tangent_frame(approaches: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x, y), each (...,3): the contact frame's tangent axes for unit approaches (...,3) = contact z. x = unit(z x e)
    with e the coordinate axis least aligned with z, y = z x x (right-handed, deterministic)."""
    z = np.asarray(approaches, dtype=np.float64)
    e = np.zeros_like(z)
    np.put_along_axis(e, np.argmin(np.abs(z), axis=-1)[..., None], 1.0, axis=-1)
    x = np.cross(z, e)
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    return x, np.cross(z, x)


def sample_contacts(mesh: trimesh.Trimesh, num: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``num`` points area-uniform on the mesh surface (object frame) and their approaches (inward unit face
    normals): ((num,3), (num,3)) float64. Degenerate faces are never drawn. The mesh should wind its faces
    consistently outward (trimesh's ``fix_normals``): an inward-wound face of a closed mesh gives an outward
    approach, whose ray then meets the object's far side first and the seal test reports 'blocked'."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    area2 = np.linalg.norm(cross, axis=1)
    if not np.any(area2 > 0):
        raise ValueError('mesh has no face with positive area')
    idx = rng.choice(f.shape[0], size=int(num), p=area2 / area2.sum())
    u, w = rng.random(int(num)), rng.random(int(num))
    su = np.sqrt(u)
    pts = (1.0 - su)[:, None] * a[idx] + (su * (1.0 - w))[:, None] * b[idx] + (su * w)[:, None] * c[idx]
    return pts, -cross[idx] / area2[idx, None]


class _MeshRaycaster:
    """An open3d ``RaycastingScene`` over one mesh (object frame) and the standoff from which rays start."""

    def __init__(self, mesh: trimesh.Trimesh, threads: int):
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
                                 o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)))
        self.extent_m = float(np.linalg.norm(np.asarray(mesh.extents, dtype=np.float64)))
        self.threads = int(threads)

    def depths(self, points: np.ndarray, directions: np.ndarray, standoff_m: float) -> np.ndarray:
        """Signed distance along each unit direction from each point to the first surface met by a ray starting
        ``standoff_m`` behind the point (negative: in front of the point); inf where the ray meets nothing."""
        p = np.asarray(points, dtype=np.float64)
        d = np.asarray(directions, dtype=np.float64)
        shape = p.shape[:-1]
        rays = np.concatenate([(p - standoff_m * d).reshape(-1, 3), np.broadcast_to(d, p.shape).reshape(-1, 3)],
                              axis=1).astype(np.float32)
        t = self.scene.cast_rays(o3d.core.Tensor(rays), nthreads=self.threads)['t_hit'].numpy()
        return (t.astype(np.float64) - standoff_m).reshape(shape)


# ----------------------------------------------------------------------------------------------------------------
# seal ([DN3] §IV-A, [DN3-S] §III)
# ----------------------------------------------------------------------------------------------------------------

def _ring_layout(params: OracleParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lateral offsets (metres, contact-frame x, y) of the rays of one seal test: (dense ring (n*s,2) on the n-gon's
    edges, vertex k*s = base vertex k), (interior (3n,2): radii r/4, r/2, 3r/4 at the vertex angles), radial
    fractions (3n,) of the interior points."""
    n, s, r = int(params.ring_vertices), int(params.ring_subsamples), params.cup_radius_m
    ang = 2.0 * np.pi * np.arange(n) / n
    verts = r * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    lam = (np.arange(s) / s)[None, :, None]
    dense = (verts[:, None, :] + lam * (np.roll(verts, -1, axis=0) - verts)[:, None, :]).reshape(-1, 2)
    fractions = np.repeat(np.array([0.25, 0.5, 0.75]), n)
    interior = fractions[:, None] * np.tile(verts, (3, 1))
    return dense, interior, fractions


def _seal_from_depths(centre: np.ndarray, ring: np.ndarray, interior: np.ndarray, fractions: np.ndarray,
                      params: OracleParams) -> SealResult:
    """The seal conditions from ray depths (metres along the approach, inf = miss): centre (N,), ring (N, n*s),
    interior (N, 3n)."""
    n, s = int(params.ring_vertices), int(params.ring_subsamples)
    r, h, lim = params.cup_radius_m, params.cup_height_m, params.spring_strain_limit
    num = centre.shape[0]
    code = np.zeros(num, dtype=np.int8)
    blocked = ~(np.abs(centre) <= params.contact_tolerance_m)
    gap = ~np.all(np.isfinite(ring), axis=1)
    bad = blocked | gap
    d = np.where(bad[:, None], 0.0, ring)  # placeholder depths where already failed (no inf arithmetic)
    dv = d[:, ::s]  # (N, n) base vertex depths
    # perimeter springs: surface path between vertices k and k+1 through the s sub-samples (lateral step c0 / s)
    c0 = 2.0 * r * math.sin(math.pi / n)
    path = np.sqrt((c0 / s) ** 2 + (np.roll(d, -1, axis=1) - d) ** 2).reshape(num, n, s).sum(axis=2)
    strain = np.abs(path / c0 - 1.0)
    # flexion springs v_k - v_{k+2} (straight)
    c2 = 2.0 * r * math.sin(2.0 * math.pi / n)
    strain = np.maximum(strain, np.abs(np.sqrt(c2 ** 2 + (np.roll(dv, -2, axis=1) - dv) ** 2) / c2 - 1.0))
    # cone springs v_k - apex; the apex is h behind the vertices' mean depth, never beyond the contact
    apex = np.minimum(dv.mean(axis=1) - h, 0.0)
    cone0 = math.hypot(r, h)
    strain = np.maximum(strain, np.abs(np.sqrt(r ** 2 + (dv - apex[:, None]) ** 2) / cone0 - 1.0))
    max_strain = np.where(bad, np.inf, strain.max(axis=1))
    strained = ~bad & (max_strain > lim)
    # interior: nothing in front of the cone faces (linear from the apex to the vertex at the same angle), no hole
    cone_depth = apex[:, None] + fractions[None, :] * (np.tile(dv, (1, 3)) - apex[:, None])
    finite = np.isfinite(interior)
    collide = np.any(finite & (interior < cone_depth - 1e-4), axis=1)  # 0.1 mm: float32 ray casting
    hole = np.any(~finite | (interior > dv.max(axis=1)[:, None] + params.hole_depth_m), axis=1)
    code[hole] = 5
    code[collide] = 4
    code[strained] = 3
    code[gap] = 2
    code[blocked] = 1
    return SealResult(ok=code == 0, code=code, max_strain=max_strain)


def _seal(caster: _MeshRaycaster, contacts: np.ndarray, approaches: np.ndarray, params: OracleParams) -> SealResult:
    c = np.asarray(contacts, dtype=np.float64).reshape(-1, 3)
    a = _unit(np.asarray(approaches, dtype=np.float64).reshape(-1, 3))
    dense, interior, fractions = _ring_layout(params)
    offsets = np.concatenate([np.zeros((1, 2)), dense, interior])  # (R, 2)
    x, y = tangent_frame(a)
    pts = c[:, None, :] + offsets[None, :, 0, None] * x[:, None, :] + offsets[None, :, 1, None] * y[:, None, :]
    standoff = caster.extent_m + params.cup_height_m + 0.01
    depth = caster.depths(pts, a[:, None, :], standoff)
    m = dense.shape[0]
    return _seal_from_depths(depth[:, 0], depth[:, 1:1 + m], depth[:, 1 + m:], fractions, params)


def seal_test(mesh: trimesh.Trimesh, contacts_obj: np.ndarray, approaches_obj: np.ndarray,
              params: OracleParams = OracleParams()) -> SealResult:
    """Seal test of N grasps (object frame; approaches unit-normalised here, pointing into the surface)
    ([DN3] §IV-A, [DN3-S] §III; see the module docstring)."""
    return _seal(_MeshRaycaster(mesh, params.raycast_threads), contacts_obj, approaches_obj, params)


# ----------------------------------------------------------------------------------------------------------------
# wrench resistance ([DN3] §IV-B, [DN3-S] §IV)
# ----------------------------------------------------------------------------------------------------------------

def wrench_resisted(contacts: np.ndarray, approaches: np.ndarray, com: np.ndarray, force_n: np.ndarray,
                    mu: Union[float, np.ndarray], gamma: Union[float, np.ndarray],
                    params: OracleParams = OracleParams()) -> np.ndarray:
    """(...) bool: the suction ring contact at ``contacts`` (...,3) with unit ``approaches`` (...,3, contact z, into
    the surface) resists the external force ``force_n`` (...,3, newtons) acting at ``com`` (...,3), all in one frame,
    with friction ``mu`` and torsional coefficient ``gamma`` (broadcast). The balancing contact wrench is unique (the
    contact spans all six wrench directions), so the QP of [DN3-S] §IV-A is the constraint check of [DN3] §IV-B."""
    z = np.asarray(approaches, dtype=np.float64)
    x, y = tangent_frame(z)
    force = np.asarray(force_n, dtype=np.float64)
    torque = np.cross(np.asarray(com, dtype=np.float64) - np.asarray(contacts, dtype=np.float64), force)
    # contact wrench = -(external wrench), in the contact frame
    fx, fy, fz = (-np.sum(e * force, axis=-1) for e in (x, y, z))
    tx, ty, tz = (-np.sum(e * torque, axis=-1) for e in (x, y, z))
    r = params.cup_radius_m
    f_n = fz + params.vacuum_force_n
    s3, s2 = math.sqrt(3.0), math.sqrt(2.0)
    elastic = math.pi * r * params.elastic_limit_n
    return ((f_n >= 0.0) & (s3 * np.abs(fx) <= mu * f_n) & (s3 * np.abs(fy) <= mu * f_n)
            & (s3 * np.abs(tz) <= r * gamma * f_n) & (s2 * np.abs(tx) <= elastic) & (s2 * np.abs(ty) <= elastic))


def robust_quality(grasps: OracleGrasps, gravity_obj: np.ndarray = REST_GRAVITY_OBJ,
                   params: OracleParams = OracleParams()) -> np.ndarray:
    """(N,) float64 in [0, 1]: robust wrench resistance ([DN3] §IV-C) of the precomputed grasps when gravity points
    along ``gravity_obj`` (object frame, any length), from the stored perturbation samples (no ray casting); 0 where
    the nominal grasp forms no seal. ``params`` must be the precomputation's (its wrench constants are used;
    checked)."""
    grasps.check_params(params)
    g = _unit(np.asarray(gravity_obj, dtype=np.float64).reshape(3))
    g_samples = rotate(-grasps.sample_rotvec.astype(np.float64), g)  # gravity in each perturbed object frame
    force = grasps.mass_kg * params.gravity_mps2 * g_samples + grasps.sample_force_noise
    mu = grasps.sample_mu.astype(np.float64)
    gamma = params.torsional_friction_coef * mu / params.friction_coef
    ok = grasps.sample_valid & wrench_resisted(grasps.sample_contacts, grasps.sample_approaches,
                                               grasps.com_obj + grasps.sample_com_offset, force, mu, gamma, params)
    return np.where(grasps.seal_ok, ok.mean(axis=1), 0.0)


def _truncated_normal(rng: np.random.Generator, mean: float, std: float, low: float, high: float,
                      size: tuple) -> np.ndarray:
    """Samples of N(mean, std) truncated to [low, high] by rejection (vectorized redraws)."""
    out = rng.normal(mean, std, size)
    bad = (out < low) | (out > high)
    while np.any(bad):
        out[bad] = rng.normal(mean, std, int(bad.sum()))
        bad = (out < low) | (out > high)
    return out


# ----------------------------------------------------------------------------------------------------------------
# precomputation
# ----------------------------------------------------------------------------------------------------------------

def _check_inputs(mesh: trimesh.Trimesh, mass_kg: float, com_obj: np.ndarray) -> np.ndarray:
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError('mesh must be a non-empty trimesh.Trimesh')
    if not (np.isfinite(mass_kg) and mass_kg > 0):
        raise ValueError('mass_kg must be a positive number')
    com = np.asarray(com_obj, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(com)):
        raise ValueError('com_obj must be finite')
    return com


def evaluate_grasps(mesh: trimesh.Trimesh, mass_kg: float, com_obj: np.ndarray, contacts_obj: np.ndarray,
                    approaches_obj: np.ndarray, params: OracleParams = OracleParams(),
                    rng: Optional[np.random.Generator] = None,
                    gravity_obj: np.ndarray = REST_GRAVITY_OBJ) -> OracleGrasps:
    """Seal, perturbation samples and robust quality (for ``gravity_obj``) of given grasps: contacts_obj (N,3) on the
    surface of ``mesh`` (object frame, metres), approaches_obj (N,3, into the surface); mass_kg; com_obj (3,) the
    centre of mass in the object frame. ``rng`` draws the perturbations (default: seed 0)."""
    com = _check_inputs(mesh, mass_kg, com_obj)
    rng = np.random.default_rng(0) if rng is None else rng
    c = np.asarray(contacts_obj, dtype=np.float64).reshape(-1, 3)
    a = _unit(np.asarray(approaches_obj, dtype=np.float64).reshape(-1, 3))
    if c.shape != a.shape:
        raise ValueError('contacts_obj and approaches_obj must both be N x 3')
    caster = _MeshRaycaster(mesh, params.raycast_threads)
    seal = _seal(caster, c, a, params)

    num, J = c.shape[0], int(params.num_perturbations)
    shape = (num, J, 3)
    # gripper pose: target point and approach ([DN3-S] §VI-A, p(u_hat | u))
    target = c[:, None, :] + rng.normal(0.0, params.grasp_translation_std_m, shape)
    approach = rotate(rng.normal(0.0, params.grasp_rotation_std_rad, shape), a[:, None, :])
    # object pose ([DN3-S] §VI-A, p(x_hat | x)), pivot at the nominal contact c: x_world = c + R (x_obj - c) + t;
    # the gripper's target point and approach expressed in the perturbed object frame
    t_obj = rng.normal(0.0, params.object_translation_std_m, shape)
    rotvec = rng.normal(0.0, params.object_rotation_std_rad, shape)
    target = c[:, None, :] + rotate(-rotvec, target - t_obj - c[:, None, :])
    approach = rotate(-rotvec, approach)
    # the cup approaches along the perturbed axis until it meets the surface
    depth = caster.depths(target, approach, caster.extent_m + params.cup_height_m + 0.01)
    valid = np.abs(depth) <= params.cup_radius_m
    contacts_s = target + np.where(valid, depth, 0.0)[..., None] * approach
    # state and disturbing wrench: centre of mass, friction, gravity-force noise ([DN3-S] §VI-A)
    com_offset = rng.normal(0.0, params.com_std_m, shape)
    mu = _truncated_normal(rng, params.friction_coef, params.friction_std, 0.0, 1.0, (num, J))
    force_noise = rng.normal(0.0, params.wrench_std_n_per_kg * float(mass_kg), shape)

    g = _unit(np.asarray(gravity_obj, dtype=np.float64).reshape(3))
    grasps = OracleGrasps(
        contacts_obj=c, approaches_obj=a, seal_ok=seal.ok, seal_code=seal.code, quality=np.zeros(num),
        gravity_obj=g, mass_kg=float(mass_kg), com_obj=com,
        sample_contacts=contacts_s.astype(np.float32), sample_approaches=approach.astype(np.float32),
        sample_valid=valid, sample_rotvec=rotvec.astype(np.float32), sample_com_offset=com_offset.astype(np.float32),
        sample_mu=mu.astype(np.float32), sample_force_noise=force_noise.astype(np.float32),
        params_digest=params.precompute_digest())
    return dataclasses.replace(grasps, quality=robust_quality(grasps, g, params))


def precompute_grasps(mesh: trimesh.Trimesh, mass_kg: float, com_obj: np.ndarray,
                      params: OracleParams = OracleParams(), seed: int = 0,
                      gravity_obj: np.ndarray = REST_GRAVITY_OBJ) -> OracleGrasps:
    """Dex-Net 3.0 precomputation on a target mesh (object frame, metres) of mass ``mass_kg`` with centre of mass
    ``com_obj``: ``params.num_contacts`` area-uniform contacts (approach = inward normal), their seal, perturbation
    samples and robust quality for ``gravity_obj`` (default: the canonical rest pose, z up). Deterministic in ``seed``
    (one ``numpy.random.Generator`` draws the contacts, then the perturbations). No caching: see ``oracle_grasps``."""
    _check_inputs(mesh, mass_kg, com_obj)
    rng = np.random.default_rng(int(seed))
    contacts, approaches = sample_contacts(mesh, params.num_contacts, rng)
    return evaluate_grasps(mesh, mass_kg, com_obj, contacts, approaches, params, rng, gravity_obj)


# ----------------------------------------------------------------------------------------------------------------
# cache
# ----------------------------------------------------------------------------------------------------------------

def cache_key(mesh: trimesh.Trimesh, mass_kg: float, com_obj: np.ndarray, params: OracleParams = OracleParams(),
              seed: int = 0) -> str:
    """Hex key of one precomputation: hash of the mesh (``mesh_cache.mesh_digest``), mass, centre of mass,
    ``params.precompute_fields()``, seed and the cache format version."""
    h = hashlib.blake2b(digest_size=20)
    h.update(f'avplug-dexnet-oracle-v{CACHE_FORMAT_VERSION}'.encode())
    h.update(mesh_digest(mesh).encode())
    h.update(np.asarray([mass_kg, *np.asarray(com_obj, dtype=np.float64).reshape(3)], dtype=np.float64).tobytes())
    h.update(repr(params.precompute_fields()).encode())
    h.update(str(int(seed)).encode())
    return h.hexdigest()


def _expected_shapes(num: int, J: int) -> dict:
    return {'contacts_obj': ((num, 3), 'f'), 'approaches_obj': ((num, 3), 'f'), 'seal_ok': ((num,), 'b'),
            'seal_code': ((num,), 'i'), 'quality': ((num,), 'f'), 'gravity_obj': ((3,), 'f'), 'com_obj': ((3,), 'f'),
            'sample_contacts': ((num, J, 3), 'f'), 'sample_approaches': ((num, J, 3), 'f'),
            'sample_valid': ((num, J), 'b'), 'sample_rotvec': ((num, J, 3), 'f'),
            'sample_com_offset': ((num, J, 3), 'f'), 'sample_mu': ((num, J), 'f'),
            'sample_force_noise': ((num, J, 3), 'f')}


def _load_checked(path: Path, key: str, params: OracleParams, mass_kg: float, com: np.ndarray) -> OracleGrasps:
    """The cached grasps in ``path``; raises ValueError (or the loader's error) unless everything checks out."""
    with np.load(path, allow_pickle=False) as data:
        arrays = {name: np.array(data[name]) for name in data.files}
    if str(arrays.get('key', np.array(''))) != key or int(arrays.get('format', -1)) != CACHE_FORMAT_VERSION:
        raise ValueError('key or format version does not match')
    for name, (shape, kind) in _expected_shapes(int(params.num_contacts), int(params.num_perturbations)).items():
        arr = arrays[name]
        if arr.shape != shape or arr.dtype.kind != kind:
            raise ValueError(f'{name}: shape {arr.shape} / dtype {arr.dtype}, expected {shape} / {kind}')
        if kind == 'f' and not np.all(np.isfinite(arr)):
            raise ValueError(f'{name} has non-finite values')
    q = arrays['quality']
    if np.any(q < 0) or np.any(q > 1) or np.any(q[~arrays['seal_ok']] != 0):
        raise ValueError('quality outside [0, 1] or non-zero without a seal')
    if np.any(np.abs(np.linalg.norm(arrays['approaches_obj'], axis=1) - 1.0) > 1e-6):
        raise ValueError('approaches are not unit vectors')
    if float(arrays['mass_kg']) != float(mass_kg) or not np.array_equal(arrays['com_obj'], com):
        raise ValueError('mass or centre of mass does not match')
    if str(arrays['params_digest']) != params.precompute_digest():
        raise ValueError('parameter digest does not match')
    if np.any(arrays['seal_ok'] != (arrays['seal_code'] == 0)) or np.any(arrays['seal_code'] >= len(SEAL_CODES)):
        raise ValueError('inconsistent seal codes')
    return OracleGrasps(**{name: arrays[name] for name in OracleGrasps.ARRAY_FIELDS},
                        mass_kg=float(arrays['mass_kg']), params_digest=str(arrays['params_digest']), key=key)


def _write_atomic(path: Path, grasps: OracleGrasps) -> None:
    """Write ``grasps`` to ``path`` as .npz (``mesh_cache.write_npz_atomic``)."""
    arrays = {name: getattr(grasps, name) for name in OracleGrasps.ARRAY_FIELDS}
    arrays.update(mass_kg=np.float64(grasps.mass_kg), params_digest=np.array(grasps.params_digest),
                  key=np.array(grasps.key), format=np.int64(CACHE_FORMAT_VERSION))
    with shutdown.deferred():  # a stop meanwhile waits for the file (a stop outside deferred() ends the process)
        write_npz_atomic(path, arrays)


class OracleCache:
    """Precomputed grasps per (mesh, mass, centre of mass, precomputation params, seed): in memory, then on disk.

    cache_dir: the folder for the .npz files; None -> ``$AVPLUG_CACHE_DIR/oracle`` if set, else
    ``~/.cache/avplug/oracle`` (read at every call). use_disk=False keeps the cache in memory only. ``stats`` counts
    'memory' and 'disk' hits, 'computed' precomputations and 'rejected' disk files (unreadable or failing the checks,
    then recomputed and rewritten)."""

    def __init__(self, cache_dir: Optional[Union[str, os.PathLike]] = None, use_disk: bool = True):
        self._cache_dir = None if cache_dir is None else Path(cache_dir)
        self.use_disk = bool(use_disk)
        self._memory: dict[str, OracleGrasps] = {}
        self.stats = {'memory': 0, 'disk': 0, 'computed': 0, 'rejected': 0}

    @property
    def directory(self) -> Path:
        if self._cache_dir is not None:
            return self._cache_dir.expanduser()
        return cache_folder('oracle')

    def path(self, key: str) -> Path:
        return self.directory / f'{key}.npz'

    def clear_memory(self) -> None:
        self._memory.clear()

    def get(self, mesh: trimesh.Trimesh, mass_kg: float, com_obj: np.ndarray, params: OracleParams = OracleParams(),
            seed: int = 0) -> OracleGrasps:
        """The precomputed grasps (canonical rest gravity): from memory, else from a valid disk file, else computed
        (and written atomically)."""
        com = _check_inputs(mesh, mass_kg, com_obj)
        key = cache_key(mesh, mass_kg, com, params, seed)
        hit = self._memory.get(key)
        if hit is not None:
            self.stats['memory'] += 1
            return hit
        path = self.path(key)
        if self.use_disk and path.exists():
            try:
                grasps = _load_checked(path, key, params, mass_kg, com)
                self.stats['disk'] += 1
                self._memory[key] = grasps
                return grasps
            except Exception as exc:  # any unreadable or inconsistent file is recomputed, never trusted
                self.stats['rejected'] += 1
                LOG.warning('oracle cache file %s rejected (%s); recomputing', path, exc)
        grasps = dataclasses.replace(precompute_grasps(mesh, mass_kg, com, params, seed), key=key)
        self.stats['computed'] += 1
        if self.use_disk:
            try:
                _write_atomic(path, grasps)
            except OSError as exc:
                LOG.warning('oracle cache file %s not written (%s)', path, exc)
        self._memory[key] = grasps
        return grasps


_DEFAULT_CACHE = OracleCache()


def default_cache() -> OracleCache:
    """The process-wide cache ``oracle_grasps`` uses."""
    return _DEFAULT_CACHE


def oracle_grasps(mesh: trimesh.Trimesh, mass_kg: float, com_obj: np.ndarray, params: OracleParams = OracleParams(),
                  seed: int = 0, cache: Optional[OracleCache] = None) -> OracleGrasps:
    """``precompute_grasps`` through a cache (default: ``default_cache()``, memory + disk)."""
    return (cache or _DEFAULT_CACHE).get(mesh, mass_kg, com_obj, params, seed)


# ----------------------------------------------------------------------------------------------------------------
# evaluation-time matching
# ----------------------------------------------------------------------------------------------------------------

def gravity_in_object_frame(T_world_object: np.ndarray) -> np.ndarray:
    """(3,) unit gravity direction in the object frame for the object's world pose (world z up)."""
    R = np.asarray(T_world_object, dtype=np.float64)[:3, :3]
    return _unit(R.T @ WORLD_GRAVITY)


def current_quality(grasps: OracleGrasps, T_world_object: np.ndarray,
                    params: OracleParams = OracleParams()) -> tuple[np.ndarray, np.ndarray, bool]:
    """(quality (N,), gravity_obj (3,), requalified): the precomputed quality when the object's gravity direction is
    within ``requalify_tolerance_deg`` of the precomputed one (e.g. any yaw of the rest pose), else ``robust_quality``
    for the current direction. ``params`` must be the precomputation's (checked)."""
    grasps.check_params(params)
    g = gravity_in_object_frame(T_world_object)
    angle = math.degrees(math.acos(float(np.clip(g @ _unit(grasps.gravity_obj), -1.0, 1.0))))
    if angle <= params.requalify_tolerance_deg:
        return np.asarray(grasps.quality), g, False
    return robust_quality(grasps, g, params), g, True


def visible_contacts(points_world: np.ndarray, T_world_camera: np.ndarray, depth_m: np.ndarray,
                     intrinsics: CameraIntrinsics, tolerance_m: float) -> np.ndarray:
    """(N,) bool: each world point lies in front of the camera (optical frame: +z forward, +x right, +y down),
    projects inside the image, and the rendered depth (H x W, z in metres, NaN = no return) at its nearest pixel is
    within ``tolerance_m`` of its camera-frame z (nothing in front of it)."""
    depth = np.asarray(depth_m)
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f'depth image is {depth.shape}, intrinsics are {intrinsics.height}x{intrinsics.width}')
    T = np.asarray(T_world_camera, dtype=np.float64)
    p = (np.asarray(points_world, dtype=np.float64).reshape(-1, 3) - T[:3, 3]) @ T[:3, :3]  # camera frame
    z = p[:, 2]
    front = z > 1e-6
    zs = np.where(front, z, 1.0)
    col = np.floor(intrinsics.fx * p[:, 0] / zs + intrinsics.cx + 0.5)
    row = np.floor(intrinsics.fy * p[:, 1] / zs + intrinsics.cy + 0.5)
    inside = front & (col >= 0) & (col < intrinsics.width) & (row >= 0) & (row < intrinsics.height)
    rendered = np.full(p.shape[0], np.nan)
    rendered[inside] = depth[row[inside].astype(np.int64), col[inside].astype(np.int64)]
    with np.errstate(invalid='ignore'):
        return inside & np.isfinite(rendered) & (np.abs(rendered - z) <= tolerance_m)


def robust_mask(grasps: OracleGrasps, quality: np.ndarray, params: OracleParams) -> np.ndarray:
    """The grasps that seal and reach the quality threshold (``quality``: ``current_quality``'s, for the target's
    current pose), whatever the view: a grasp is available from a view only if it is among these."""
    return grasps.seal_ok & (quality >= params.quality_threshold)


def grasps_in_world(grasps: OracleGrasps, T_world_object: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The grasps' contacts (N x 3, metres) and approaches (N x 3 unit, into the surface) in the world frame, for
    the target at T_world_object (4x4)."""
    T_o = np.asarray(T_world_object, dtype=np.float64)
    return grasps.contacts_obj @ T_o[:3, :3].T + T_o[:3, 3], grasps.approaches_obj @ T_o[:3, :3].T


def match_grasps(grasps: OracleGrasps, T_world_object: np.ndarray, T_world_camera: np.ndarray, depth_m: np.ndarray,
                 intrinsics: CameraIntrinsics, params: OracleParams = OracleParams(),
                 quality: Optional[tuple] = None) -> OracleMatch:
    """Match the precomputed grasps to one rendered view (see the module docstring): the target's pose
    T_world_object (4x4), the camera pose T_world_camera (4x4, optical frame), the rendered depth image (H x W
    float32 metres, NaN = no return) and its intrinsics. ``params`` must be the precomputation's (plus any
    evaluation-time fields). Returns the available grasps best-first; the caller checks their tool paths against the
    true scene in that order. ``quality``: ``current_quality``'s answer for this pose when the caller has it already
    (it only changes when the object moves)."""
    T_o = np.asarray(T_world_object, dtype=np.float64)
    T_c = np.asarray(T_world_camera, dtype=np.float64)
    quality, g, requalified = quality if quality is not None else current_quality(grasps, T_o, params)
    contacts_w, approaches_w = grasps_in_world(grasps, T_o)
    cos = np.clip(approaches_w @ T_c[:3, 2], -1.0, 1.0)
    angle_deg = np.degrees(np.arccos(cos))
    aligned = angle_deg <= params.max_approach_angle_deg
    visible = visible_contacts(contacts_w, T_c, depth_m, intrinsics, params.visibility_tolerance_m)
    robust = robust_mask(grasps, quality, params)
    available = visible & aligned & robust
    idx = np.flatnonzero(available)
    order = idx[np.lexsort((angle_deg[idx], -quality[idx]))]
    return OracleMatch(visible=visible, aligned=aligned, robust=robust, available=available, quality=quality,
                       approach_angle_deg=angle_deg, order=order, contacts_world=contacts_w[order],
                       approaches_world=approaches_w[order], qualities=quality[order], gravity_obj=g,
                       requalified=requalified)
