"""Suction grasp execution in the settled pybullet scene (issue 3, "Grasp execution"; seed Fig. 3.2 (E)).

Tool: ``avplug_nodes.core.suction_grasp.GripperModel`` (``GraspExecutionParams.gripper``), the very model the grasp
planner sweeps: suction cup, shaft, camera body and wrist flange, coaxial, in the *grasp frame* (origin at the cup's
lip = the contact, +z = approach direction, +x = the planning camera's +x made perpendicular to the approach, as the
planner's ``grasp_pose_matrix``; without a camera pose, the no-roll rule of ``avplug_nodes.core.sphere.look_at_pose``).

Sequence:
1. Approach: the tool moves on the straight line from ``standoff`` behind the contact point to the contact point.
   ``standoff``: ``standoff_m`` if set, else (default) the planner's rule: the tool starts where it is at the view,
   its lip cup + shaft (``GripperModel.lip_ahead_of_camera_m``) in front of the camera, so standoff = max(0,
   (contact - camera) . approach - lip_ahead), the sweep the planner's map and workcell checks test (until
   2026-12-17 the lip started at the camera, 12.5 cm behind where the robot is: the flange then met a cabinet the
   real tool stays clear of); without a camera pose, ``DEFAULT_STANDOFF_M`` (0.25 m).
   Collision verdict against the *exact* object meshes (not pybullet's convex-hull collision shapes, which are
   bigger than the rendered mesh of non-convex objects: spray bottle, CFL): every object's mesh surface (the target's
   but for the ``target_patch_m`` patch the cup seals on) is sampled on a barycentric grid of ``surface_spacing_m`` (1.5 mm; cached per mesh) and posed; the continuous swept
   volume of the tool is tested analytically with the planner's kernel (``GripperModel.sweep_hits``), and the first
   touch along the motion is found by bisection. The fixed bodies (boxes, exact in pybullet) are tested with pybullet's
   closest-point query at ``approach_step_m`` steps. Any touch -> failure
   ``'collision: tool touched <name> during approach'`` (the body touched first along the motion).
2. Seal: a ray along the approach must meet the target within ``contact_tolerance_m`` (10 mm) of the contact point,
   and the angle between the approach and the inward surface normal there must be <= ``seal_tolerance_deg`` (30 deg,
   gqcnn's suction limit, FACTS.md); else failure ``'no seal: ...'``.
3. Attach: a fixed pybullet constraint (max force ``suction_force_n``) joins the target to the tool.
4. Lift: the tool rises 0.3 m straight up at ``lift_speed_mps`` while the physics runs (the tool is kinematic: it
   pushes whatever it sweeps through; tool-object contacts are enabled only for the objects whose exact mesh the
   tool's lift sweep touches, so a convex hull alone never gets pushed), then the scene settles for ``hold_s``. The tool touching a fixed body (the
   counter's cabinet) during the lift -> failure ``'collision: ... during lift'``.
5. Outcome, measured against a **control** (CONTRACT.md: "beyond a no-tool control"): before the tool exists, the
   settled scene is stepped for as long as the execution can simulate (lift + hold) with no tool, recording every
   object's pose after each step, and then restored (pybullet ``saveState`` / ``restoreState``); the control is
   cached per scene state (``Scene.cached_control``), so policies run from one checkpoint share it. Every other
   object's displacement (origin moved, metres) and tilt (angle between the z axes, degrees) is taken between its
   final pose and its control pose after the same number of steps; ``disturbed`` = objects that moved > 1 cm or
   tilted > 10 deg beyond the control. An object that moves that much in the control itself is ``drifting`` (not yet
   at rest): reported, never blamed on the grasp. Success = the target rose by at least 90 % of the lift and nothing
   was disturbed.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np
import pybullet as pb
import trimesh

from avplug_nodes.core.mesh_cache import BoundedCache, mesh_digest
from avplug_nodes.core.sphere import look_at_pose
from avplug_nodes.core.suction_grasp import DEFAULT_GRIPPER, GripperModel, PointBlocks, grasp_pose_matrix
from avplug_nodes.core.types import SuctionGrasp
from sim_bridge.open3d_import import o3d
from sim_bridge.scene import TIME_STEP_S, Scene, _quat_xyzw

DEFAULT_STANDOFF_M = 0.25  # approach length when the planning camera is unknown
CUP_RADIUS_M = DEFAULT_GRIPPER.cup_diameter_m / 2.0


@dataclass
class GraspExecutionParams:
    """Tolerances and motion of a grasp execution (metres, seconds, degrees, newtons); ``gripper``: the tool."""

    standoff_m: Optional[float] = None  # None: from the planning camera (the planner's rule), see the docstring
    approach_step_m: float = 0.004
    contact_tolerance_m: float = 0.010
    seal_tolerance_deg: float = 30.0
    suction_force_n: float = 60.0
    lift_m: float = 0.30
    lift_speed_mps: float = 0.25
    hold_s: float = 0.3
    moved_limit_m: float = 0.01
    tilt_limit_deg: float = 10.0
    min_lift_fraction: float = 0.9
    surface_spacing_m: float = 0.0015
    target_patch_m: float = 0.012  # the target's surface this close to the contact is the cup's (the planner's patch)
    gripper: GripperModel = DEFAULT_GRIPPER


@dataclass
class GraspExecutionResult:
    """Outcome. displacements: name -> {'moved_m', 'tilt_deg'} beyond the no-tool control, for every object but the
    target; disturbed: names beyond the limits; drifting: names that moved beyond the limits in the control itself;
    trajectory: tool (grasp-frame) poses 4x4 in the world [approach start, contact, lift end]
    (as far as the tool got)."""

    success: bool
    reason: str
    target_lift_m: float = 0.0
    displacements: dict = field(default_factory=dict)
    disturbed: list = field(default_factory=list)
    trajectory: list = field(default_factory=list)
    drifting: list = field(default_factory=list)

    def to_dict(self) -> dict:
        """JSON-ready form (trajectory as lists of 16 floats, row-major)."""
        return {'success': bool(self.success), 'reason': self.reason, 'target_lift_m': float(self.target_lift_m),
                'displacements': {k: {kk: float(vv) for kk, vv in v.items()} for k, v in self.displacements.items()},
                'disturbed': list(self.disturbed), 'drifting': list(self.drifting),
                'trajectory': [np.asarray(T, float).reshape(-1).tolist() for T in self.trajectory]}


def grasp_frame(contact_world: np.ndarray, approach_world: np.ndarray) -> np.ndarray:
    """4x4 T_world_grasp: origin at the contact point, +z along the (normalised) approach, no-roll rule for x/y."""
    a = np.asarray(approach_world, dtype=np.float64)
    n = np.linalg.norm(a)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError('approach direction must be a finite non-zero vector')
    c = np.asarray(contact_world, dtype=np.float64)
    T = look_at_pose(c - a / n, c)
    T[:3, 3] = c
    return T


def tool_pose(grasp: SuctionGrasp, T_world_camera: Optional[np.ndarray] = None) -> np.ndarray:
    """4x4 T_world_grasp of the tool at the contact: the planner's ``grasp_pose_matrix`` (x = the camera's x made
    perpendicular to the approach) given the planning camera, else ``grasp_frame``. Raises ValueError on a bad
    approach."""
    a = np.asarray(grasp.approach_world, dtype=np.float64)
    n = np.linalg.norm(a)
    if not np.isfinite(n) or n < 1e-9 or not np.isfinite(np.asarray(grasp.contact_world, dtype=np.float64)).all():
        raise ValueError('approach direction must be a finite non-zero vector and the contact finite')
    if T_world_camera is None:
        return grasp_frame(grasp.contact_world, a)
    g = SuctionGrasp(np.asarray(grasp.contact_world, dtype=np.float64), a / n, grasp.quality)
    return grasp_pose_matrix(g, np.asarray(T_world_camera, dtype=np.float64))


def _tool_body(client: int, gripper: GripperModel) -> int:
    """A kinematic (mass 0) compound body of the gripper model's parts (grasp frame); moved by resetting its pose."""
    types, radii, lengths, halves, positions = [], [], [], [], []
    for s0, s1, kind, a, b in gripper.shapes():
        if kind == 0.0:
            types.append(pb.GEOM_CYLINDER)
            radii.append(float(a))
            lengths.append(float(s1 - s0))
            halves.append([0.0, 0.0, 0.0])
        else:
            types.append(pb.GEOM_BOX)
            radii.append(0.0)
            lengths.append(0.0)
            halves.append([float(a), float(b), float(s1 - s0) / 2.0])
        positions.append([0.0, 0.0, -float(s0 + s1) / 2.0])
    shape = pb.createCollisionShapeArray(types, radii=radii, lengths=lengths, halfExtents=halves,
                                         collisionFramePositions=positions, physicsClientId=client)
    body = pb.createMultiBody(0.0, shape, -1, [0.0, 0.0, 10.0], physicsClientId=client)
    return body


_SURFACE_CACHE: BoundedCache[np.ndarray] = BoundedCache(64)


def surface_points(mesh: trimesh.Trimesh, spacing_m: float) -> np.ndarray:
    """(N, 3) points on ``mesh``'s surface (its own frame): every triangle's barycentric grid with edges of at most
    ``spacing_m`` (so no surface point is farther than ~``spacing_m`` / sqrt(3) from a sample). Cached per mesh."""
    return _SURFACE_CACHE.get((mesh_digest(mesh), float(spacing_m)), lambda: _surface_points(mesh, spacing_m))


def _surface_points(mesh: trimesh.Trimesh, spacing_m: float) -> np.ndarray:
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    A, B, C = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    longest = np.max(np.stack([np.linalg.norm(B - A, axis=1), np.linalg.norm(C - B, axis=1),
                               np.linalg.norm(A - C, axis=1)]), axis=0)
    ks = np.maximum(1, np.ceil(longest / spacing_m)).astype(np.int64)
    out = [v]
    for k in np.unique(ks):
        sel = ks == k
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing='ij')
        keep = (i + j) <= k
        bi, bj = i[keep] / k, j[keep] / k  # (G,) barycentric weights of B and C
        a_, b_, c_ = A[sel], B[sel], C[sel]
        out.append((a_[:, None, :] + bi[None, :, None] * (b_ - a_)[:, None, :]
                    + bj[None, :, None] * (c_ - a_)[:, None, :]).reshape(-1, 3))
    pts = _unique_rows(np.round(np.concatenate(out), 7))
    pts.setflags(write=False)  # shared through the cache
    return pts


def _unique_rows(points: np.ndarray) -> np.ndarray:
    """``np.unique(points, axis=0)`` (rows sorted by x, then y, then z; duplicates dropped), the same array, by a
    lexsort of the columns: ~9x faster on the 0.7 M grid points of a standing object, where np.unique's sort of
    structured rows took 2 s of every process's first grasp execution."""
    rows = points[np.lexsort((points[:, 2], points[:, 1], points[:, 0]))]
    first = np.ones(len(rows), dtype=bool)
    first[1:] = np.any(rows[1:] != rows[:-1], axis=1)
    return rows[first]


def _first_touch_m(q_tool: np.ndarray, gripper: GripperModel, standoff_m: float) -> float:
    """Largest distance behind the contact (metres) at which the approaching tool touches one of the tool-frame
    points ``q_tool`` (all of which it does touch somewhere in [0, standoff_m]); bisection to 0.1 mm."""
    lo, hi = 0.0, float(standoff_m)  # hit over [lo, standoff] is true; find the largest such lo
    while hi - lo > 1e-4:
        mid = 0.5 * (lo + hi)
        shifted = q_tool + np.array([0.0, 0.0, mid])  # the tool at mid behind the contact
        if gripper.sweep_hits(shifted, (0.0, 0.0, -1.0), standoff_m - mid).any():
            lo = mid
        else:
            hi = mid
    return lo


def _object_approach_hit(scene: Scene, poses: dict, T_contact: np.ndarray, gripper: GripperModel,
                         standoff_m: float, spacing_m: float, target_patch_m: float) -> tuple[Optional[str], float]:
    """(name, distance behind the contact of the first touch) of the object the approaching tool touches first
    (exact mesh surfaces), or (None, -1). The target counts too, except its surface within ``target_patch_m`` of the
    contact (the patch the cup seals on): the shaft, camera or flange must not run into the target itself."""
    R, c = T_contact[:3, :3], T_contact[:3, 3]
    reach = standoff_m + gripper.length_m + gripper.radius_m
    radial_m = gripper.radius_m + 1e-3
    best, best_s = None, -1.0
    for o in scene.objects:
        T = poses[o.name]
        # the cull below keeps tool-frame points with -reach <= z <= radius_m within radial_m of the axis: all lie
        # within radial_m of the axis segment, so an object whose bounding ball is farther has none (exact, and it
        # skips posing the surface samples of every object away from the approach)
        if _beyond_segment(o, T, spacing_m, c - R[:, 2] * reach, c + R[:, 2] * gripper.radius_m, radial_m):
            continue
        pts = surface_points(o.mesh, spacing_m) @ T[:3, :3].T + T[:3, 3]
        if o.is_target:
            pts = pts[np.einsum('ij,ij->i', pts - c, pts - c) > target_patch_m ** 2]
        q = (pts - c) @ R  # tool frame
        # cheap cull: only points near the swept cylinder
        near = (q[:, 2] <= gripper.radius_m) & (q[:, 2] >= -reach) & \
               (np.einsum('ij,ij->i', q[:, :2], q[:, :2]) <= radial_m ** 2)
        if not near.any():
            continue
        q = q[near]
        hit = gripper.sweep_hits(q, (0.0, 0.0, -1.0), standoff_m)
        if hit.any():
            s = _first_touch_m(q[hit], gripper, standoff_m)
            if s > best_s:
                best, best_s = o.name, s
    return best, best_s


def _beyond_segment(obj, T_world_object: np.ndarray, spacing_m: float, a: np.ndarray, b: np.ndarray,
                    margin_m: float) -> bool:
    """True when every surface sample of ``obj`` (a scene object: its ``mesh``, object frame; posed by
    ``T_world_object``) is farther than ``margin_m`` from the world segment a-b (metres), by the samples' bounding
    ball (``surface_ball``): conservative, so True is exact."""
    centre, radius = surface_ball(obj.mesh, spacing_m)
    centre_w = T_world_object[:3, :3] @ centre + T_world_object[:3, 3]
    return bool(_segment_distance(centre_w[None, :], a, b)[0] > radius + margin_m)


_BALL_CACHE: BoundedCache[tuple] = BoundedCache(64)
_BLOCK_CACHE: BoundedCache[PointBlocks] = BoundedCache(64)


def surface_ball(mesh: trimesh.Trimesh, spacing_m: float) -> tuple[np.ndarray, float]:
    """(centre, radius) of a ball holding every ``surface_points`` sample, object frame, metres; cached per mesh."""
    def build() -> tuple[np.ndarray, float]:
        pts = surface_points(mesh, spacing_m)
        centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
        return centre, float(np.linalg.norm(pts - centre, axis=1).max())

    return _BALL_CACHE.get((mesh_digest(mesh), float(spacing_m)), build)


def surface_blocks(mesh: trimesh.Trimesh, spacing_m: float) -> tuple[PointBlocks, np.ndarray, float]:
    """(``surface_points`` grouped into 2 cm blocks, then ``surface_ball``'s centre and radius), object frame, for the
    sweep kernel; cached per mesh."""
    blocks = _BLOCK_CACHE.get((mesh_digest(mesh), float(spacing_m)),
                              lambda: PointBlocks.build(surface_points(mesh, spacing_m)))
    return (blocks, *surface_ball(mesh, spacing_m))


class SceneSurface:
    """Every object's surface as world-frame point blocks (``surface_blocks`` posed) with a bounding sphere each,
    rebuilt when the scene's poses change (``scene.version``)."""

    def __init__(self, scene: Scene, params: GraspExecutionParams):
        self.scene = scene
        self.params = params
        self._version = None
        self.bodies: list[tuple[str, bool, PointBlocks, np.ndarray, float]] = []  # (name, is_target, blocks, c, r)

    def current(self) -> list[tuple[str, bool, PointBlocks, np.ndarray, float]]:
        if self._version != self.scene.version:
            poses = self.scene.object_poses()
            self.bodies = []
            for o in self.scene.objects:
                local, centre, radius = surface_blocks(o.mesh, self.params.surface_spacing_m)
                T = poses[o.name]
                self.bodies.append((o.name, o.is_target, local.transformed(T), T[:3, :3] @ centre + T[:3, 3], radius))
            self._version = self.scene.version
        return self.bodies


def _segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of each (N, 3) point from the segment a-b."""
    ab = b - a
    t = np.clip(((points - a) @ ab) / max(float(ab @ ab), 1e-18), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


def tool_path_blocked(scene: Scene, grasp: SuctionGrasp, T_world_camera: Optional[np.ndarray],
                      params: GraspExecutionParams = GraspExecutionParams(),
                      surface: Optional[SceneSurface] = None) -> Optional[str]:
    """Why the tool's straight path cannot be taken, or None when it is free — checked kinematically against the
    true scene, nothing moves: the approach from the camera (``approach_standoff_m``) to the contact as in
    ``execute_grasp``, then the lift by ``lift_m`` straight up with the target on the cup. The objects' exact
    surfaces (``SceneSurface``; the target's own but for the cup's patch, on approach) are tested with the planner's
    exact swept-volume kernel, objects whose bounding sphere is far from the motion skipped; the fixed boxes (exact
    in pybullet) with pybullet's closest-point query at ``approach_step_m`` steps. This is the seed's simulation
    oracle's collision test (the real scene, not the observed cloud)."""
    try:
        T_contact = tool_pose(grasp, T_world_camera)
    except ValueError as exc:
        return f'invalid grasp: {exc}'
    gripper = params.gripper
    standoff = approach_standoff_m(T_contact, params, T_world_camera)
    surface = surface or SceneSurface(scene, params)
    R, c = T_contact[:3, :3], T_contact[:3, 3]
    a = R[:, 2]
    up = np.array([0.0, 0.0, 1.0])
    up_tool = R.T @ up
    reach = gripper.radius_m + 1e-3
    back = c - a * (standoff + gripper.length_m)  # the flange's end when the lip is standoff behind the contact
    tool_mid = c - a * (0.5 * gripper.length_m)
    for name, is_target, blocks, centre, radius in surface.current():
        # bounding spheres first: the approach covers the segment back..c within reach, the lift the tool moved up
        if _segment_distance(centre[None, :], back, c)[0] <= radius + reach:
            # the approach from standoff behind the contact = the tool at the contact moving back by standoff; the
            # target's own surface counts but for the patch the cup seals on
            if gripper.sweep_touches(blocks, T_contact, (0.0, 0.0, -1.0), standoff,
                                     exclude_centre=c if is_target else None,
                                     exclude_radius_m=params.target_patch_m):
                return f'approach touches {name}'
        if not is_target and _segment_distance(centre[None, :], tool_mid, tool_mid + up * params.lift_m)[0] <= \
                radius + reach + 0.5 * gripper.length_m:
            if gripper.sweep_touches(blocks, T_contact, up_tool, params.lift_m):
                return f'lift touches {name}'
    return _static_path_hit(scene, T_contact, standoff, params)


def _static_path_hit(scene: Scene, T_contact: np.ndarray, standoff_m: float,
                     params: GraspExecutionParams) -> Optional[str]:
    """'approach touches X' / 'lift touches X' for the first fixed body the tool meets along its path, or None."""
    c = scene.client
    statics = {b.body_id: b.name for b in scene.static_bodies}
    if not statics:
        return None
    tool = _tool_body(c, params.gripper)
    quat = _quat_xyzw(T_contact[:3, :3])  # the orientation never changes along the path
    a = T_contact[:3, 2]
    n_app = max(1, int(np.ceil(standoff_m / params.approach_step_m)))
    n_lift = max(1, int(np.ceil(params.lift_m / params.approach_step_m)))
    stages = (('approach', [T_contact[:3, 3] - a * s for s in np.linspace(standoff_m, 0.0, n_app + 1)]),
              ('lift', [T_contact[:3, 3] + np.array([0.0, 0.0, z]) for z in np.linspace(0.0, params.lift_m, n_lift + 1)]))
    try:
        for stage, positions in stages:
            for position in positions:
                pb.resetBasePositionAndOrientation(tool, position.tolist(), quat, physicsClientId=c)
                name = _touching(c, tool, statics)
                if name is not None:
                    return f'{stage} touches {name}'
    finally:
        pb.removeBody(tool, physicsClientId=c)
    return None


def _set_position(client: int, body: int, T: np.ndarray, quat_xyzw: list[float]) -> None:
    """Put ``body`` at T's position with the orientation ``quat_xyzw`` (T's rotation, converted once by the caller:
    the conversion cost more than the physics step it preceded)."""
    pb.resetBasePositionAndOrientation(body, T[:3, 3].tolist(), quat_xyzw, physicsClientId=client)


def _touching(client: int, tool: int, bodies: dict[int, str]) -> Optional[str]:
    """Name of the first body the tool touches (closest distance <= 0), or None."""
    for body, name in bodies.items():
        if pb.getClosestPoints(tool, body, 0.0, physicsClientId=client):
            return name
    return None


def _tilt_deg(R0: np.ndarray, R1: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(float(R0[:, 2] @ R1[:, 2]), -1.0, 1.0))))


def approach_standoff_m(T_contact: np.ndarray, params: GraspExecutionParams,
                        T_world_camera: Optional[np.ndarray] = None) -> float:
    """Approach length (metres behind the contact where the tool's lip starts): ``params.standoff_m`` if set, else
    the planner's rule given the planning camera: the tool is at the view, its lip ``lip_ahead_of_camera_m`` (cup +
    shaft) in front of the camera, so max(0, (contact - camera) . approach - lip_ahead) (the sweep of the grasp
    planner's map and workcell checks, ``suction_grasp.MapSweeps``); without a camera, ``DEFAULT_STANDOFF_M``."""
    if params.standoff_m is not None:
        return float(params.standoff_m)
    if T_world_camera is None:
        return DEFAULT_STANDOFF_M
    cam = np.asarray(T_world_camera, dtype=np.float64)[:3, 3]
    depth = float((T_contact[:3, 3] - cam) @ T_contact[:3, 2])
    return max(0.0, depth - params.gripper.lip_ahead_of_camera_m)


def _lift_steps(params: GraspExecutionParams) -> tuple[int, int]:
    """(lift steps, hold steps) of the physics during an execution."""
    return (max(1, int(np.ceil(params.lift_m / (params.lift_speed_mps * TIME_STEP_S)))),
            int(round(params.hold_s / TIME_STEP_S)))


def control_run(scene: Scene, params: GraspExecutionParams) -> list[dict]:
    """The no-tool control: object poses (name -> 4x4) after 0, 1, ... lift + hold steps of the untouched scene,
    which is then put back exactly as it was (module docstring, step 5)."""
    c = scene.client
    n = sum(_lift_steps(params))
    state = pb.saveState(physicsClientId=c)
    poses = [scene.object_poses()]
    try:
        for _ in range(n):
            pb.stepSimulation(physicsClientId=c)
            poses.append(scene.object_poses())
    finally:
        pb.restoreState(stateId=state, physicsClientId=c)
        pb.removeState(state, physicsClientId=c)
    return poses


def execute_grasp(scene: Scene, grasp: SuctionGrasp, params: GraspExecutionParams = GraspExecutionParams(),
                  T_world_camera: Optional[np.ndarray] = None) -> GraspExecutionResult:
    """Run one suction grasp in ``scene`` (modifies it: the target stays attached to the tool afterwards).

    T_world_camera: 4x4 pose of the camera the grasp was planned from (optical frame): sets the tool's roll and the
    approach start like the planner's sweep; None -> the no-roll rule and ``DEFAULT_STANDOFF_M``."""
    c = scene.client
    target = scene.target
    try:
        T_contact = tool_pose(grasp, T_world_camera)
    except ValueError as exc:
        return GraspExecutionResult(False, f'invalid grasp: {exc}')
    approach = T_contact[:3, 2]
    control = scene.cached_control(sum(_lift_steps(params)), lambda: control_run(scene, params))
    before = control[0]
    statics = {b.body_id: b.name for b in scene.static_bodies}
    gripper = params.gripper
    standoff = approach_standoff_m(T_contact, params, T_world_camera)

    tool = _tool_body(c, gripper)
    pb.setCollisionFilterPair(tool, target.body_id, -1, -1, 0, physicsClientId=c)
    T_start = T_contact.copy()
    T_start[:3, 3] = T_contact[:3, 3] - approach * standoff
    trajectory = [T_start]

    # 1. approach, kinematically: objects against their exact meshes (continuous sweep), fixed boxes in pybullet
    hit, hit_s = _object_approach_hit(scene, before, T_contact, gripper, standoff, params.surface_spacing_m,
                                      params.target_patch_m)
    n_steps = max(1, int(np.ceil(standoff / params.approach_step_m)))
    T = T_contact.copy()
    quat = _quat_xyzw(T_contact[:3, :3])  # the tool only translates, on approach and lift
    for s in np.linspace(standoff, 0.0, n_steps + 1):
        if s < hit_s:
            break  # an object is touched before this point of the motion
        T[:3, 3] = T_contact[:3, 3] - approach * s
        _set_position(c, tool, T, quat)
        static_hit = _touching(c, tool, statics)
        if static_hit is not None:
            hit, hit_s = static_hit, float(s)
            break
    if hit is not None:
        T = T_contact.copy()
        T[:3, 3] = T_contact[:3, 3] - approach * hit_s
        trajectory.append(T)
        return _finish(scene, control, 0, False, f'collision: tool touched {hit} during approach', 0.0, trajectory,
                       params)
    trajectory.append(T_contact.copy())

    # 2. seal: the target surface along the approach, near the contact, facing the cup
    mesh_w = target.mesh.copy().apply_transform(before[target.name])
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(mesh_w.vertices.astype(np.float32)),
                     o3d.core.Tensor(mesh_w.faces.astype(np.uint32)))
    back = 0.05
    ray = np.concatenate([T_contact[:3, 3] - approach * back, approach]).astype(np.float32)[None]
    ans = rc.cast_rays(o3d.core.Tensor(ray))
    t_hit = float(ans['t_hit'].numpy()[0])
    if not np.isfinite(t_hit) or abs(t_hit - back) > params.contact_tolerance_m:
        miss = 'misses the target' if not np.isfinite(t_hit) else f'meets the target {abs(t_hit - back) * 1e3:.1f} mm away'
        return _finish(scene, control, 0, False, f'no seal: the approach ray {miss}', 0.0, trajectory, params)
    normal = ans['primitive_normals'].numpy()[0].astype(np.float64)
    angle = float(np.degrees(np.arccos(np.clip(abs(float(normal @ approach)), -1.0, 1.0))))
    if angle > params.seal_tolerance_deg:
        return _finish(scene, control, 0, False, f'no seal: surface normal {angle:.1f} deg from the approach '
                       f'(limit {params.seal_tolerance_deg:g})', 0.0, trajectory, params)

    # 3. attach: a fixed constraint holding the target where it is relative to the tool
    pos_t, quat_t = pb.getBasePositionAndOrientation(target.body_id, physicsClientId=c)
    inv_pos, inv_quat = pb.invertTransform(T_contact[:3, 3].tolist(), quat)
    rel_pos, rel_quat = pb.multiplyTransforms(inv_pos, inv_quat, pos_t, quat_t)
    cid = pb.createConstraint(tool, -1, target.body_id, -1, pb.JOINT_FIXED, [0, 0, 0], rel_pos, [0, 0, 0],
                              rel_quat, physicsClientId=c)
    pb.changeConstraint(cid, maxForce=params.suction_force_n, physicsClientId=c)

    # 4. lift. The tool only pushes the objects its exact swept volume touches: pybullet contacts with the rest would
    # come from their convex hulls alone (e.g. the hull filling a spray bottle's neck), not from the objects.
    up_tool = T_contact[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    lift_mid = T_contact[:3, 3] - approach * (0.5 * gripper.length_m)
    lift_up = np.array([0.0, 0.0, params.lift_m])
    lift_margin_m = 0.5 * gripper.length_m + gripper.radius_m + 1e-3
    for o in scene.objects:
        if o.is_target:
            continue
        T_o = before[o.name]
        # the lifted tool stays within its half length + radius of its axis midpoint's path: farther objects are
        # not touched (tool_path_blocked's cull), without posing their surface samples
        if _beyond_segment(o, T_o, params.surface_spacing_m, lift_mid, lift_mid + lift_up, lift_margin_m):
            pb.setCollisionFilterPair(tool, o.body_id, -1, -1, 0, physicsClientId=c)
            continue
        q = (surface_points(o.mesh, params.surface_spacing_m) @ T_o[:3, :3].T + T_o[:3, 3] - T_contact[:3, 3]) \
            @ T_contact[:3, :3]
        if not gripper.sweep_hits(q, up_tool, params.lift_m).any():
            pb.setCollisionFilterPair(tool, o.body_id, -1, -1, 0, physicsClientId=c)
    z0 = float(before[target.name][2, 3])
    n_lift, n_hold = _lift_steps(params)
    T = T_contact.copy()
    for k in range(1, n_lift + 1):
        T[2, 3] = T_contact[2, 3] + params.lift_m * k / n_lift
        _set_position(c, tool, T, quat)
        pb.stepSimulation(physicsClientId=c)
        if k % 6 == 0 or k == n_lift:
            hit = _touching(c, tool, statics)
            if hit is not None:
                trajectory.append(T.copy())
                return _finish(scene, control, k, False, f'collision: tool touched {hit} during lift',
                               scene.object_pose(target)[2, 3] - z0, trajectory, params)
    for _ in range(n_hold):
        pb.stepSimulation(physicsClientId=c)
    trajectory.append(T.copy())
    lift = float(scene.object_pose(target)[2, 3] - z0)
    if lift < params.min_lift_fraction * params.lift_m:
        return _finish(scene, control, n_lift + n_hold, False, f'target came up only {lift * 100:.1f} cm', lift,
                       trajectory, params)
    return _finish(scene, control, n_lift + n_hold, True, 'ok', lift, trajectory, params)


def _finish(scene: Scene, control: list[dict], steps: int, ok: bool, reason: str, lift_m: float, trajectory: list,
            params: GraspExecutionParams) -> GraspExecutionResult:
    """The outcome after ``steps`` simulated steps, against the control after as many (module docstring, step 5)."""
    scene.bump_version()
    after = scene.object_poses()
    before, reference = control[0], control[min(steps, len(control) - 1)]
    disp, disturbed, drifting = {}, [], []
    for o in scene.objects:
        if o.is_target:
            continue
        moved = float(np.linalg.norm(after[o.name][:3, 3] - reference[o.name][:3, 3]))
        tilt = _tilt_deg(reference[o.name][:3, :3], after[o.name][:3, :3])
        disp[o.name] = {'moved_m': moved, 'tilt_deg': tilt}
        if moved > params.moved_limit_m or tilt > params.tilt_limit_deg:
            disturbed.append(o.name)
        drift = float(np.linalg.norm(reference[o.name][:3, 3] - before[o.name][:3, 3]))
        if drift > params.moved_limit_m or _tilt_deg(before[o.name][:3, :3], reference[o.name][:3, :3]) > \
                params.tilt_limit_deg:
            drifting.append(o.name)
    if ok and disturbed:
        ok, reason = False, f'disturbed: {", ".join(disturbed)}'
    return GraspExecutionResult(ok, reason, float(lift_m), disp, disturbed, trajectory, drifting)
