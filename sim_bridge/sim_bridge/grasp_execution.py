"""Suction grasp execution in the settled pybullet scene (issue 3, "Grasp execution"; seed Fig. 3.2 (E)).

Tool (``TOOL_PARTS``, in the *grasp frame*: origin at the suction cup's lip, +z = approach direction, axes from the
no-roll rule of ``avplug_nodes.core.sphere.look_at_pose``): a 15 mm suction cup (Dex-Net 3.0) 20 mm long, a 24 mm
shaft to 140 mm behind the lip, and the wrist camera body (90 x 30 x 40 mm) on the image-up side of the shaft.

Sequence:
1. Approach: the tool moves on the straight line from ``standoff_m`` (0.25 m) behind the contact point to the contact
   point, in 4 mm steps. At every step pybullet's exact closest-point query tests the tool against every body but the
   target; any touch -> failure ``'collision: tool touched <name> during approach'``.
2. Seal: a ray along the approach must meet the target within ``contact_tolerance_m`` (10 mm) of the contact point,
   and the angle between the approach and the inward surface normal there must be <= ``seal_tolerance_deg`` (30 deg,
   gqcnn's suction limit, FACTS.md); else failure ``'no seal: ...'``.
3. Attach: a fixed pybullet constraint (max force ``suction_force_n``) joins the target to the tool.
4. Lift: the tool rises 0.3 m straight up at ``lift_speed_mps`` while the physics runs (the tool is kinematic: it
   pushes whatever it sweeps through), then the scene settles for ``hold_s``. The tool touching a fixed body (the
   counter's cabinet) during the lift -> failure ``'collision: ... during lift'``.
5. Outcome: every other object's displacement (origin moved, metres) and tilt (angle between its initial and final
   z axes, degrees); ``disturbed`` = objects that moved > 1 cm or tilted > 10 deg. Success = the target rose by at
   least 90 % of the lift and nothing was disturbed.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np
import open3d as o3d
import pybullet as pb

from avplug_nodes.core.sphere import look_at_pose
from avplug_nodes.core.types import SuctionGrasp
from sim_bridge.scene import TIME_STEP_S, Scene, _quat_xyzw

# (shape, half extents or (radius, length), centre in the grasp frame)
CUP_RADIUS_M = 0.0075
TOOL_PARTS = (
    ('cylinder', (CUP_RADIUS_M, 0.020), (0.0, 0.0, -0.010)),
    ('cylinder', (0.012, 0.120), (0.0, 0.0, -0.080)),
    ('box', (0.045, 0.015, 0.020), (0.0, -0.030, -0.110)),
)


@dataclass
class GraspExecutionParams:
    """Tolerances and motion of a grasp execution (metres, seconds, degrees, newtons)."""

    standoff_m: float = 0.25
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


@dataclass
class GraspExecutionResult:
    """Outcome. displacements: name -> {'moved_m', 'tilt_deg'} for every object but the target; disturbed: names
    beyond the limits; trajectory: tool (grasp-frame) poses 4x4 in the world [approach start, contact, lift end]
    (as far as the tool got)."""

    success: bool
    reason: str
    target_lift_m: float = 0.0
    displacements: dict = field(default_factory=dict)
    disturbed: list = field(default_factory=list)
    trajectory: list = field(default_factory=list)

    def to_dict(self) -> dict:
        """JSON-ready form (trajectory as lists of 16 floats, row-major)."""
        return {'success': bool(self.success), 'reason': self.reason, 'target_lift_m': float(self.target_lift_m),
                'displacements': {k: {kk: float(vv) for kk, vv in v.items()} for k, v in self.displacements.items()},
                'disturbed': list(self.disturbed),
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


def _tool_body(client: int) -> int:
    """A kinematic (mass 0) compound body of the tool parts; moved by resetting its pose."""
    types, radii, lengths, halves, positions = [], [], [], [], []
    for kind, dims, centre in TOOL_PARTS:
        if kind == 'cylinder':
            types.append(pb.GEOM_CYLINDER)
            radii.append(dims[0])
            lengths.append(dims[1])
            halves.append([0.0, 0.0, 0.0])
        else:
            types.append(pb.GEOM_BOX)
            radii.append(0.0)
            lengths.append(0.0)
            halves.append(list(dims))
        positions.append(list(centre))
    shape = pb.createCollisionShapeArray(types, radii=radii, lengths=lengths, halfExtents=halves,
                                         collisionFramePositions=positions, physicsClientId=client)
    body = pb.createMultiBody(0.0, shape, -1, [0.0, 0.0, 10.0], physicsClientId=client)
    return body


def _set_pose(client: int, body: int, T: np.ndarray) -> None:
    pb.resetBasePositionAndOrientation(body, T[:3, 3].tolist(), _quat_xyzw(T[:3, :3]), physicsClientId=client)


def _touching(client: int, tool: int, bodies: dict[int, str]) -> Optional[str]:
    """Name of the first body the tool touches (closest distance <= 0), or None."""
    for body, name in bodies.items():
        if pb.getClosestPoints(tool, body, 0.0, physicsClientId=client):
            return name
    return None


def _tilt_deg(R0: np.ndarray, R1: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(float(R0[:, 2] @ R1[:, 2]), -1.0, 1.0))))


def execute_grasp(scene: Scene, grasp: SuctionGrasp,
                  params: GraspExecutionParams = GraspExecutionParams()) -> GraspExecutionResult:
    """Run one suction grasp in ``scene`` (modifies it: the target stays attached to the tool afterwards)."""
    c = scene.client
    target = scene.target
    try:
        T_contact = grasp_frame(grasp.contact_world, grasp.approach_world)
    except ValueError as exc:
        return GraspExecutionResult(False, f'invalid grasp: {exc}')
    approach = T_contact[:3, 2]
    before = scene.object_poses()
    others = {o.body_id: o.name for o in scene.objects if not o.is_target}
    statics = {b.body_id: b.name for b in scene.static_bodies}
    obstacles = {**statics, **others}

    tool = _tool_body(c)
    pb.setCollisionFilterPair(tool, target.body_id, -1, -1, 0, physicsClientId=c)
    trajectory = []

    # 1. approach, kinematically
    n_steps = max(1, int(np.ceil(params.standoff_m / params.approach_step_m)))
    T = T_contact.copy()
    for k, s in enumerate(np.linspace(params.standoff_m, 0.0, n_steps + 1)):
        T[:3, 3] = T_contact[:3, 3] - approach * s
        _set_pose(c, tool, T)
        if k == 0:
            trajectory.append(T.copy())
        hit = _touching(c, tool, obstacles)
        if hit is not None:
            trajectory.append(T.copy())
            return _finish(scene, before, False, f'collision: tool touched {hit} during approach', 0.0, trajectory,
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
        return _finish(scene, before, False, f'no seal: the approach ray {miss}', 0.0, trajectory, params)
    normal = ans['primitive_normals'].numpy()[0].astype(np.float64)
    angle = float(np.degrees(np.arccos(np.clip(abs(float(normal @ approach)), -1.0, 1.0))))
    if angle > params.seal_tolerance_deg:
        return _finish(scene, before, False, f'no seal: surface normal {angle:.1f} deg from the approach '
                       f'(limit {params.seal_tolerance_deg:g})', 0.0, trajectory, params)

    # 3. attach: a fixed constraint holding the target where it is relative to the tool
    pos_t, quat_t = pb.getBasePositionAndOrientation(target.body_id, physicsClientId=c)
    inv_pos, inv_quat = pb.invertTransform(T_contact[:3, 3].tolist(), _quat_xyzw(T_contact[:3, :3]))
    rel_pos, rel_quat = pb.multiplyTransforms(inv_pos, inv_quat, pos_t, quat_t)
    cid = pb.createConstraint(tool, -1, target.body_id, -1, pb.JOINT_FIXED, [0, 0, 0], rel_pos, [0, 0, 0],
                              rel_quat, physicsClientId=c)
    pb.changeConstraint(cid, maxForce=params.suction_force_n, physicsClientId=c)

    # 4. lift
    z0 = float(before[target.name][2, 3])
    n_lift = max(1, int(np.ceil(params.lift_m / (params.lift_speed_mps * TIME_STEP_S))))
    T = T_contact.copy()
    for k in range(1, n_lift + 1):
        T[2, 3] = T_contact[2, 3] + params.lift_m * k / n_lift
        _set_pose(c, tool, T)
        pb.stepSimulation(physicsClientId=c)
        if k % 6 == 0 or k == n_lift:
            hit = _touching(c, tool, statics)
            if hit is not None:
                trajectory.append(T.copy())
                return _finish(scene, before, False, f'collision: tool touched {hit} during lift',
                               scene.object_pose(target)[2, 3] - z0, trajectory, params)
    for _ in range(int(round(params.hold_s / TIME_STEP_S))):
        pb.stepSimulation(physicsClientId=c)
    trajectory.append(T.copy())
    lift = float(scene.object_pose(target)[2, 3] - z0)
    if lift < params.min_lift_fraction * params.lift_m:
        return _finish(scene, before, False, f'target came up only {lift * 100:.1f} cm', lift, trajectory, params)
    return _finish(scene, before, True, 'ok', lift, trajectory, params)


def _finish(scene: Scene, before: dict, ok: bool, reason: str, lift_m: float, trajectory: list,
            params: GraspExecutionParams) -> GraspExecutionResult:
    scene.version += 1
    after = scene.object_poses()
    disp, disturbed = {}, []
    for o in scene.objects:
        if o.is_target:
            continue
        moved = float(np.linalg.norm(after[o.name][:3, 3] - before[o.name][:3, 3]))
        tilt = _tilt_deg(before[o.name][:3, :3], after[o.name][:3, :3])
        disp[o.name] = {'moved_m': moved, 'tilt_deg': tilt}
        if moved > params.moved_limit_m or tilt > params.tilt_limit_deg:
            disturbed.append(o.name)
    if ok and disturbed:
        ok, reason = False, f'disturbed: {", ".join(disturbed)}'
    return GraspExecutionResult(ok, reason, float(lift_m), disp, disturbed, trajectory)
