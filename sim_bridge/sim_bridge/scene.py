"""The seed's simulated scenes (§4): a worksurface with N = 10 objects plus the target, settled in pybullet.

World frame: origin at the worksurface centre, z up, worksurface at z = 0, the 0.4 m x 0.4 m worksurface is
|x|, |y| <= 0.2 m. Static bodies:

* ``tabletop``: a 0.6 m x 0.6 m table slab (top at z = 0) under the worksurface.
* ``counter`` / ``physical_counter``: a counter slab (x in [-0.5, 0.3] m, y in [-0.7, 0.7] m), a back wall at
  x <= -0.3 m, and a wall cabinet above it: a box x in [-0.5, 0.1] m, y in [-0.7, 0.7] m, z in [0.5, 0.85] m. The
  cabinet blocks top-down views (a camera at theta = 0 on the 0.6 m sphere is inside it) and the tool; the counter's
  part of V (theta >= 55 deg) keeps the camera below its underside.

Composition (seed §4): tier 1 = 2 flashlights, 2 spray bottles, 5 spiral bulbs; tier 2 = the flashlights replaced by
2 fire extinguishers; tier 3 = 2 extinguishers, 2 flashlights, 2 spray bottles, 3 spiral bulbs; plus the target:
the seed's A19 bulb by default, or another known target (``SceneConfig.target``, one of ``objects.TARGET_KINDS``: a
mug, a YCB cracker box, a YCB mustard bottle); the bulb is placed last, the larger targets first
(``TARGETS_PLACED_FIRST``).

Placement (seed §4: "uniformly sampling the locations ... and positioning them in a stable pose"), all draws from
``numpy.random.default_rng(seed)``: each object first draws its resting pose from its stable-pose distribution
(``resting_poses``: trimesh's quasi-static drop model on the collision hull, probability-weighted, computed once per
mesh and cached), then its reference point (the centre of mass's projection) uniform in the worksurface and its yaw
uniform, redrawn while its posed footprint polygon (plus a 3 mm gap) overlaps an already placed one or leaves the
support region (the table, or the counter in front of the back wall), so nothing interpenetrates. So the target A19
bulb and the CFLs lie on their sides (the drop model gives them 99 % and 95 %); the other targets too rest as the
drop model (the planner's footprint prior) says: the mug mostly on its side, 11 % upright; the cracker box 71 % on
a large face, 11 % standing on an end; the mustard bottle mostly on its broad side, 3 % standing. Extinguishers,
spray bottles and flashlights are placed standing (``UPRIGHT_KINDS``): people put them down that way, whereas the drop model would lay
them down (it gives them only 0.5 %, 3 % and 2 % upright); and the seed's tier 2 "replaces the flashlights from tier 1
with 1.6x higher and 1.7x wider fire extinguishers", which only reads as the heights of standing objects. pybullet (DIRECT mode, fixed 1/240 s step,
deterministic overlapping pairs, fixed solver iterations) then settles the scene until every object is at rest.
Same config -> the same poses, bit for bit.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable, Optional, Sequence

import numpy as np
import pybullet as pb
import trimesh
from scipy.spatial import ConvexHull

from avplug_nodes.core.mesh_cache import BoundedCache, mesh_digest
from avplug_nodes.core.stable_poses import collision_com, stable_poses
from sim_bridge import objects as objlib
from sim_bridge.sensing import SENSING_MODES

SCENES = ('tabletop', 'counter', 'physical_counter')
ARM_MODES = ('floating', 'fetch')
TIER_COMPOSITION: dict[int, dict[str, int]] = {
    1: {'flashlight': 2, 'spray_bottle': 2, 'spiral_bulb': 5},
    2: {'fire_extinguisher': 2, 'spray_bottle': 2, 'spiral_bulb': 5},
    3: {'fire_extinguisher': 2, 'flashlight': 2, 'spray_bottle': 2, 'spiral_bulb': 3},
}
WORKSURFACE_HALF_EXTENT_M = 0.2
TIME_STEP_S = 1.0 / 240.0
PLACEMENT_GAP_M = 0.003
SPAWN_HEIGHT_M = 5e-4  # objects start this far above their rest height so nothing starts in penetration
REST_LINEAR_MPS = 2e-3
REST_ANGULAR_RADPS = 2e-2
REST_STEPS = 12  # consecutive steps at rest before settling stops
MAX_SETTLE_STEPS = 720  # 3 s of simulated time
# pybullet rolling friction (lever arm, m): 1 mm stops a lying bulb or CFL (near-round hull) rolling within ~0.5 s;
# at 0.1 mm some roll on for seconds and the scene never settles
ROLLING_FRICTION_M = 1e-3
REST_MODES = ('stable', 'given')
# built-in kinds that people put down standing on their base (not in a drop-model stable pose)
UPRIGHT_KINDS = frozenset({'fire_extinguisher', 'spray_bottle', 'flashlight'})
MIN_POSE_PROBABILITY = 1e-4  # stable poses rarer than this are dropped (numerical slivers of the hull)
# (x_min, x_max, y_min, y_max) metres: where footprints may lie, i.e. on the support slab and clear of the back wall
SUPPORT_REGION_XY_M: dict[str, tuple[float, float, float, float]] = {
    'tabletop': (-0.3, 0.3, -0.3, 0.3),
    'counter': (-0.3, 0.3, -0.7, 0.7),
    'physical_counter': (-0.3, 0.3, -0.7, 0.7),
}

TABLE_COLOR = (128, 128, 136)
COUNTER_COLOR = (150, 140, 128)
CABINET_COLOR = (205, 195, 170)
WALL_COLOR = (215, 215, 210)


@dataclass
class SceneConfig:
    """What to build. scene: 'tabletop' | 'counter' | 'physical_counter'; tier 1..3 (ignored with a scene file);
    seed: placement (and noise) seed; scene_file: path of a YAML scene file (see ``scene_file``); arm_mode:
    'floating' (any pose on V) or 'fetch' (FetchArm IK); depth_noise_std_m: depth noise at 1 m (0 = off); sensing:
    'ideal' (exact depth and colour) or 'realistic' (a structured-light sensor, ``sim_bridge.sensing``; its lighting
    derives from seed through its own stream, so placement does not change; needs depth_noise_std_m = 0); target:
    the tier's known target, one of ``objects.TARGET_KINDS`` (ignored with a scene file, which names its own)."""

    scene: str = 'tabletop'
    tier: int = 1
    seed: int = 0
    scene_file: Optional[str] = None
    arm_mode: str = 'floating'
    depth_noise_std_m: float = 0.0
    sensing: str = 'ideal'
    target: str = objlib.TARGET_OBJECT

    def __post_init__(self) -> None:
        if self.scene not in SCENES:
            raise ValueError(f'scene must be one of {SCENES}, got {self.scene!r}')
        check_target(self.target)
        if int(self.tier) not in TIER_COMPOSITION or int(self.tier) != self.tier:
            raise ValueError(f'tier must be 1, 2 or 3, got {self.tier!r}')
        if self.arm_mode not in ARM_MODES:
            raise ValueError(f'arm_mode must be one of {ARM_MODES}, got {self.arm_mode!r}')
        if not np.isfinite(self.depth_noise_std_m) or self.depth_noise_std_m < 0:
            raise ValueError(f'depth_noise_std_m must be >= 0, got {self.depth_noise_std_m!r}')
        if self.sensing not in SENSING_MODES:
            raise ValueError(f'sensing must be one of {SENSING_MODES}, got {self.sensing!r}')
        if self.sensing == 'realistic' and self.depth_noise_std_m > 0:
            raise ValueError('sensing=realistic has its own depth noise model: depth_noise_std_m must be 0')
        self.tier = int(self.tier)
        self.seed = int(self.seed)


@dataclass
class ObjectRequest:
    """One object to put in a scene. pose: None (uniform placement), (x, y, yaw_deg) on the worksurface (standing as
    the mesh is given), or a full 4x4 T_world_object (dropped from there and settled). mesh in its object frame (z up,
    resting at z = 0). rest (only for pose None): 'stable' (a resting pose drawn from the mesh's stable-pose
    distribution), 'given' (standing as the mesh is given), or None: 'stable' for the built-in kinds except
    ``UPRIGHT_KINDS``, 'given' for everything else (a user mesh's file already says how it rests)."""

    kind: str
    mesh: trimesh.Trimesh
    color_rgb: tuple[int, int, int]
    mass_kg: float
    is_target: bool = False
    pose: Optional[object] = None
    name: Optional[str] = None
    rest: Optional[str] = None

    def rest_mode(self) -> str:
        """'stable' or 'given' (``rest`` resolved, see the class docstring)."""
        if self.rest is not None:
            if self.rest not in REST_MODES:
                raise ValueError(f'object {self.name or self.kind}: rest must be one of {REST_MODES}, got {self.rest!r}')
            return self.rest
        return 'stable' if self.kind in objlib.OBJECT_SPECS and self.kind not in UPRIGHT_KINDS else 'given'


@dataclass(frozen=True)
class SceneCheckpoint:
    """A saved pybullet state of a ``Scene`` (``Scene.checkpoint``) and the pose version it had."""

    state_id: int
    version: int
    bodies: frozenset  # the pybullet body ids that existed (a restore removes the others first)


@dataclass
class SceneObject:
    """An object of a built scene; ``mesh`` in the object frame, ``body_id`` its pybullet body."""

    name: str
    kind: str
    mesh: trimesh.Trimesh
    color_rgb: tuple[int, int, int]
    mass_kg: float
    is_target: bool
    body_id: int
    com_local: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @cached_property
    def T_body_mesh(self) -> np.ndarray:
        """4x4 pose of the mesh frame in the pybullet body frame (whose origin is the centre of mass); built once,
        since ``Scene.object_pose`` runs after every physics step of a grasp's control run."""
        return trimesh.transformations.translation_matrix(-self.com_local)


@dataclass
class StaticBody:
    """A fixed body (table, counter, cabinet, wall): mesh in the world frame."""

    name: str
    mesh_world: trimesh.Trimesh
    color_rgb: tuple[int, int, int]
    body_id: int


def builtin_request(kind: str, is_target: bool = False, pose=None, name: Optional[str] = None) -> ObjectRequest:
    """An ObjectRequest for a built-in object type of ``objects.OBJECT_SPECS``."""
    spec = objlib.OBJECT_SPECS[kind]
    return ObjectRequest(kind, objlib.object_mesh(kind), spec.color_rgb, spec.mass_kg, is_target, pose, name)


# Known targets placed before the distractors (largest first): their expected footprint (over the drop model's poses)
# is the largest of a scene -- mug 81 cm^2, mustard bottle 136 cm^2, cracker box 269 cm^2, against at most 67 cm^2
# (spray bottle) for a distractor. Placed last, the cracker box found no free spot in 400 draws in 31-43 % of the
# seeded tier scenes. The seed's bulb (48 cm^2) stays last, as it always was (its scenes do not change).
TARGETS_PLACED_FIRST = frozenset({'mug', 'cracker_box', 'mustard_bottle'})


def check_target(target: str) -> str:
    """``target`` if it is a known target kind (``objects.TARGET_KINDS``); ValueError naming the allowed ones."""
    if target not in objlib.TARGET_KINDS:
        raise ValueError(f"target must be one of {', '.join(objlib.TARGET_KINDS)}, got {target!r}")
    return target


def tier_requests(tier: int, target: str = objlib.TARGET_OBJECT) -> list[ObjectRequest]:
    """The target (``target``, one of ``objects.TARGET_KINDS``) plus the tier's distractors (largest first, which
    makes rejection placement converge fast)."""
    order = ('fire_extinguisher', 'spray_bottle', 'flashlight', 'spiral_bulb')
    reqs = [builtin_request(check_target(target), is_target=True, name='target')]
    comp = TIER_COMPOSITION[tier]
    for kind in order:
        for i in range(comp.get(kind, 0)):
            reqs.append(builtin_request(kind, name=f'{kind}_{i}'))
    # the seed's bulb is placed last (among the small ones) so its location is as uniform as everybody else's; the
    # other targets first (``TARGETS_PLACED_FIRST``)
    return reqs if target in TARGETS_PLACED_FIRST else reqs[1:] + reqs[:1]


def _box(extents, centre) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(centre))


STATIC_COLORS = {'table': TABLE_COLOR, 'counter': COUNTER_COLOR, 'back_wall': WALL_COLOR, 'cabinet': CABINET_COLOR}


def static_meshes(scene: str) -> list[tuple[str, trimesh.Trimesh, tuple[int, int, int]]]:
    """(name, world mesh, colour) of the scene's fixed bodies: the robot's workcell model
    (``avplug_nodes.core.workcell``; see the module docstring for sizes)."""
    from avplug_nodes.core.workcell import workcell_boxes

    return [(b.name, _box(b.size_m, b.centre_m), STATIC_COLORS[b.name])
            for b in workcell_boxes('tabletop' if scene == 'tabletop' else 'counter')]


def yaw_pose(x_m: float, y_m: float, yaw_rad: float, z_m: float = 0.0) -> np.ndarray:
    """4x4 T_world_object of an upright object at (x, y, z) rotated by yaw about z."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = (x_m, y_m, z_m)
    return T


def footprint_radius_m(mesh: trimesh.Trimesh) -> float:
    """Radius of the object's footprint circle about its z axis (metres)."""
    return float(np.max(np.linalg.norm(mesh.vertices[:, :2], axis=1)))


def _footprint(points_xy: np.ndarray) -> np.ndarray:
    """Convex hull (K x 2, counter-clockwise) of points on the support plane."""
    return np.ascontiguousarray(points_xy[ConvexHull(points_xy).vertices], dtype=np.float64)


@dataclass(frozen=True)
class RestingPoses:
    """How an object can rest on the worksurface.

    transforms: P x 4 x 4 T_plane_object, each putting the mesh's lowest point on z = 0 with its (collision) centre of
    mass above the origin (x = y = 0: the reference point). probabilities: P, summing to 1. footprints: per pose the
    convex polygon (K x 2, counter-clockwise, metres, relative to the reference point) of the posed hull projected on
    the plane; radii_m: per pose the largest distance of that polygon from the reference point.
    """

    transforms: np.ndarray
    probabilities: np.ndarray
    footprints: tuple[np.ndarray, ...]
    radii_m: np.ndarray


_RESTING_CACHE: BoundedCache[RestingPoses] = BoundedCache(64)


def resting_poses(mesh: trimesh.Trimesh, mode: str = 'stable') -> RestingPoses:
    """The object's resting poses, cached per (mode, mesh geometry) so that building many scenes stays fast.

    mode 'stable': ``avplug_nodes.core.stable_poses.stable_poses`` (the quasi-static drop model on the collision hull
    with the collision centre of mass — the one function the planner's footprint prior uses too); poses below
    MIN_POSE_PROBABILITY are dropped, the rest renormalized. mode 'given': the one pose the mesh is given in (the
    identity, reference point = the object-frame origin).
    """
    if mode not in REST_MODES:
        raise ValueError(f'rest mode must be one of {REST_MODES}, got {mode!r}')
    return _RESTING_CACHE.get((mode, mesh_digest(mesh)), lambda: _compute_resting_poses(mesh, mode))


def _compute_resting_poses(mesh: trimesh.Trimesh, mode: str) -> RestingPoses:
    hull = mesh.convex_hull
    hull_verts = np.asarray(hull.vertices, dtype=np.float64)
    if mode == 'given':
        transforms = np.eye(4)[None]
        probs = np.ones(1)
    else:
        poses = stable_poses(mesh, MIN_POSE_PROBABILITY)
        transforms, probs = poses.transforms.copy(), poses.probabilities.copy()
    footprints = tuple(_footprint((hull_verts @ T[:3, :3].T + T[:3, 3])[:, :2]) for T in transforms)
    radii = np.array([float(np.max(np.linalg.norm(f, axis=1))) for f in footprints])
    for a in (transforms, probs, radii, *footprints):
        a.setflags(write=False)  # shared through the cache
    return RestingPoses(transforms, probs, footprints, radii)


def polygon_separation_m(a: np.ndarray, b: np.ndarray) -> float:
    """Separating-axis gap of two convex counter-clockwise polygons (K x 2, metres): the largest separation along an
    edge normal of either. > 0: apart by at least that much; <= 0: they overlap."""
    best = -np.inf
    for p, q in ((a, b), (b, a)):
        e = np.roll(p, -1, axis=0) - p
        n = np.stack([e[:, 1], -e[:, 0]], axis=1)  # outward normals of a counter-clockwise polygon
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-15)
        sep = np.min(q @ n.T, axis=0) - np.einsum('ij,ij->i', n, p)
        best = max(best, float(sep.max()))
    return best


def _rotated(poly: np.ndarray, yaw_rad: float, x_m: float, y_m: float) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return poly @ np.array([[c, s], [-s, c]]) + (x_m, y_m)


def place_objects(requests: Sequence[ObjectRequest], rng: np.random.Generator,
                  half_extent_m: float = WORKSURFACE_HALF_EXTENT_M, max_tries: int = 400,
                  region_xy_m: Optional[tuple[float, float, float, float]] = None) -> list[np.ndarray]:
    """4x4 initial poses (T_world_object, world frame, metres): explicit poses as given; every other object draws a
    resting pose (``resting_poses`` of its ``rest_mode``, probability-weighted), then its reference point uniform in
    the worksurface and a uniform yaw, redrawn while its posed footprint comes within PLACEMENT_GAP_M of an already
    placed one or leaves ``region_xy_m`` ((x_min, x_max, y_min, y_max), None: anywhere).

    Draw order per object (fixed, so a seed gives the same scene): pose index, then (x, y, yaw) per try.
    Raises RuntimeError when an object cannot be placed in ``max_tries`` draws (an over-full scene file).
    """
    poses: list[Optional[np.ndarray]] = [None] * len(requests)
    placed: list[tuple[float, float, float, np.ndarray]] = []  # (x, y, bounding radius, world footprint polygon)
    for i, req in enumerate(requests):
        if req.pose is None:
            continue
        pose = np.asarray(req.pose, dtype=np.float64)
        if pose.shape == (3,):
            pose = yaw_pose(pose[0], pose[1], np.radians(pose[2]))
        elif pose.shape != (4, 4):
            raise ValueError(f'object {req.name or req.kind}: pose must be (x, y, yaw_deg) or 4x4, got {pose.shape}')
        poses[i] = pose
        poly = _footprint((np.asarray(req.mesh.convex_hull.vertices) @ pose[:3, :3].T + pose[:3, 3])[:, :2])
        r = float(np.max(np.linalg.norm(poly - pose[:2, 3], axis=1)))
        placed.append((pose[0, 3], pose[1, 3], r, poly))
    for i, req in enumerate(requests):
        if poses[i] is not None:
            continue
        rest = resting_poses(req.mesh, req.rest_mode())
        k = int(rng.choice(len(rest.probabilities), p=rest.probabilities)) if len(rest.probabilities) > 1 else 0
        local, r = rest.footprints[k], float(rest.radii_m[k])
        for _ in range(max_tries):
            x, y = rng.uniform(-half_extent_m, half_extent_m, 2)
            yaw = rng.uniform(0.0, 2.0 * np.pi)
            poly = _rotated(local, yaw, x, y)
            if region_xy_m is not None:
                lo, hi = poly.min(axis=0), poly.max(axis=0)
                if (lo[0] < region_xy_m[0] + PLACEMENT_GAP_M or hi[0] > region_xy_m[1] - PLACEMENT_GAP_M
                        or lo[1] < region_xy_m[2] + PLACEMENT_GAP_M or hi[1] > region_xy_m[3] - PLACEMENT_GAP_M):
                    continue
            # bounding circles first (cheap, decides most pairs), the polygons only where the circles meet
            if all(np.hypot(x - px, y - py) >= r + pr + PLACEMENT_GAP_M
                   or polygon_separation_m(poly, ppoly) >= PLACEMENT_GAP_M for px, py, pr, ppoly in placed):
                break
        else:
            raise RuntimeError(f'could not place {req.name or req.kind} without overlap in {max_tries} draws')
        poses[i] = yaw_pose(x, y, yaw) @ rest.transforms[k]
        placed.append((x, y, r, poly))
    return poses  # type: ignore[return-value]


def _quat_xyzw(R: np.ndarray) -> list[float]:
    q = trimesh.transformations.quaternion_from_matrix(np.block([[R, np.zeros((3, 1))], [np.zeros((1, 3)), 1]]))
    return [float(q[1]), float(q[2]), float(q[3]), float(q[0])]  # trimesh is wxyz, pybullet xyzw


def pose_from_pybullet(position, quat_xyzw) -> np.ndarray:
    """4x4 from a pybullet position + xyzw quaternion."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(pb.getMatrixFromQuaternion(quat_xyzw)).reshape(3, 3)
    T[:3, 3] = position
    return T


class Scene:
    """A built, settled pybullet world. ``objects`` (the target among them), ``static_bodies``; owns its client."""

    def __init__(self, config: SceneConfig, requests: Optional[Sequence[ObjectRequest]] = None,
                 scene_kind: Optional[str] = None):
        self.config = config
        self.scene_kind = scene_kind or config.scene
        if self.scene_kind not in SCENES:
            raise ValueError(f'scene must be one of {SCENES}, got {self.scene_kind!r}')
        reqs = list(requests) if requests is not None else tier_requests(config.tier, config.target)
        if sum(r.is_target for r in reqs) != 1:
            raise ValueError(f'a scene needs exactly one target object, got {sum(r.is_target for r in reqs)}')
        self.client = pb.connect(pb.DIRECT)
        self._setup_physics()
        self.static_bodies = [self._add_static(n, m, c) for n, m, c in static_meshes(self.scene_kind)]
        rng = np.random.default_rng(config.seed)
        poses = place_objects(reqs, rng, region_xy_m=SUPPORT_REGION_XY_M[self.scene_kind])
        self.objects: list[SceneObject] = []
        used: dict[str, int] = {}
        for req, pose in zip(reqs, poses):
            name = req.name or f'{req.kind}_{used.get(req.kind, 0)}'
            used[req.kind] = used.get(req.kind, 0) + 1
            if any(o.name == name for o in self.objects):
                raise ValueError(f'duplicate object name {name!r}')
            self.objects.append(self._add_object(name, req, pose))
        self._versions = itertools.count(1)
        self.version = 0  # a new, never reused value whenever object poses change (caches key on it)
        self.settle_steps = self.settle()
        # an object still moving after MAX_SETTLE_STEPS: the scene never settled (reported, never silently used)
        self.unsettled = self.moving_objects()
        self._control_cache: dict[tuple[int, int], list[dict]] = {}

    # --- building ----------------------------------------------------------------------------------------------
    def _setup_physics(self) -> None:
        c = self.client
        pb.resetSimulation(physicsClientId=c)
        pb.setPhysicsEngineParameter(fixedTimeStep=TIME_STEP_S, numSolverIterations=50, numSubSteps=0,
                                     deterministicOverlappingPairs=1, enableFileCaching=0, physicsClientId=c)
        pb.setGravity(0.0, 0.0, -9.81, physicsClientId=c)

    def _add_static(self, name: str, mesh: trimesh.Trimesh, color) -> StaticBody:
        half = mesh.extents / 2.0
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half.tolist(), physicsClientId=self.client)
        body = pb.createMultiBody(0.0, shape, -1, mesh.bounds.mean(axis=0).tolist(), physicsClientId=self.client)
        pb.changeDynamics(body, -1, lateralFriction=0.6, collisionMargin=2e-4, physicsClientId=self.client)
        return StaticBody(name, mesh, tuple(color), body)

    def _add_object(self, name: str, req: ObjectRequest, pose: np.ndarray) -> SceneObject:
        c = self.client
        hull = req.mesh.convex_hull
        com = collision_com(req.mesh)
        # the pybullet base frame is the centre of mass; the mesh (object) frame sits at -com in it
        shape = pb.createCollisionShape(pb.GEOM_MESH, vertices=(hull.vertices - com).tolist(), physicsClientId=c)
        T = np.asarray(pose, dtype=np.float64).copy()
        T[2, 3] += SPAWN_HEIGHT_M
        T_com = T @ trimesh.transformations.translation_matrix(com)
        body = pb.createMultiBody(float(req.mass_kg), shape, -1, T_com[:3, 3].tolist(), _quat_xyzw(T_com[:3, :3]),
                                  physicsClientId=c)
        pb.changeDynamics(body, -1, lateralFriction=0.6, spinningFriction=1e-3, rollingFriction=ROLLING_FRICTION_M,
                          restitution=0.0, linearDamping=0.04, angularDamping=0.04, collisionMargin=2e-4,
                          physicsClientId=c)
        return SceneObject(name, req.kind, req.mesh, tuple(req.color_rgb), float(req.mass_kg), req.is_target, body,
                           com)

    # --- physics -----------------------------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        for _ in range(n):
            pb.stepSimulation(physicsClientId=self.client)
        self.bump_version()

    def bump_version(self) -> None:
        """Mark the object poses as changed: ``version`` takes a value it never had (renderer, surfaces and the
        control cache key on it)."""
        self.version = next(self._versions)

    def _body_ids(self) -> list[int]:
        c = self.client
        return [pb.getBodyUniqueId(i, physicsClientId=c) for i in range(pb.getNumBodies(physicsClientId=c))]

    def checkpoint(self) -> 'SceneCheckpoint':
        """The physics state now (poses, velocities, contacts as pybullet saves them), to ``restore`` later: the
        benchmark runs every policy of one scene from the same settled state."""
        return SceneCheckpoint(pb.saveState(physicsClientId=self.client), self.version, frozenset(self._body_ids()))

    def restore(self, checkpoint: 'SceneCheckpoint') -> None:
        """Back to ``checkpoint``: the tool bodies and suction constraints an execution added are removed first
        (pybullet restores a state only onto the bodies it was saved with), then the state is restored and
        ``version`` returns to the checkpoint's (the poses are exactly those again)."""
        c = self.client
        for i in reversed(range(pb.getNumConstraints(physicsClientId=c))):
            pb.removeConstraint(pb.getConstraintUniqueId(i, physicsClientId=c), physicsClientId=c)
        for body in self._body_ids():
            if body not in checkpoint.bodies:
                pb.removeBody(body, physicsClientId=c)
        pb.restoreState(stateId=checkpoint.state_id, physicsClientId=c)
        self.version = checkpoint.version

    def cached_control(self, steps: int, run: Callable[[], list[dict]]) -> list[dict]:
        """``run()`` (a no-tool control of ``steps`` steps from the state now), cached per (state, steps): the
        policies restored onto one checkpoint share it."""
        key = (self.version, int(steps))
        if key not in self._control_cache:
            self._control_cache[key] = run()
        return self._control_cache[key]

    def max_speeds(self) -> tuple[float, float]:
        """(max linear m/s, max angular rad/s) over the objects."""
        lin, ang = 0.0, 0.0
        for o in self.objects:
            v, w = pb.getBaseVelocity(o.body_id, physicsClientId=self.client)
            lin = max(lin, float(np.linalg.norm(v)))
            ang = max(ang, float(np.linalg.norm(w)))
        return lin, ang

    def moving_objects(self) -> list[str]:
        """Names of the objects above the rest thresholds (REST_LINEAR_MPS, REST_ANGULAR_RADPS) right now."""
        out = []
        for o in self.objects:
            v, w = pb.getBaseVelocity(o.body_id, physicsClientId=self.client)
            if np.linalg.norm(v) >= REST_LINEAR_MPS or np.linalg.norm(w) >= REST_ANGULAR_RADPS:
                out.append(o.name)
        return out

    @property
    def settled(self) -> bool:
        """Whether every object came to rest while the scene was built."""
        return not self.unsettled

    def settle(self, max_steps: int = MAX_SETTLE_STEPS) -> int:
        """Step until every object is at rest for REST_STEPS consecutive steps; returns the steps taken."""
        calm = 0
        for i in range(1, max_steps + 1):
            pb.stepSimulation(physicsClientId=self.client)
            lin, ang = self.max_speeds()
            calm = calm + 1 if (lin < REST_LINEAR_MPS and ang < REST_ANGULAR_RADPS) else 0
            if calm >= REST_STEPS:
                break
        self.bump_version()
        return i

    # --- queries -----------------------------------------------------------------------------------------------
    @property
    def target(self) -> SceneObject:
        return next(o for o in self.objects if o.is_target)

    @property
    def object_names(self) -> list[str]:
        return [o.name for o in self.objects]

    def object(self, name: str) -> SceneObject:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(f'no object {name!r} in the scene')

    def object_pose(self, obj: SceneObject) -> np.ndarray:
        """4x4 T_world_object (the mesh frame) of one object."""
        pos, quat = pb.getBasePositionAndOrientation(obj.body_id, physicsClientId=self.client)
        return pose_from_pybullet(pos, quat) @ obj.T_body_mesh

    def object_poses(self) -> dict[str, np.ndarray]:
        return {o.name: self.object_pose(o) for o in self.objects}

    def close(self) -> None:
        if self.client is not None and pb.isConnected(physicsClientId=self.client):
            pb.disconnect(physicsClientId=self.client)
        self.client = None
