"""Support-plane footprints of the known target: stable poses x z-rotations -> convex polygons and weights (seed §3.2).

"Fully Occluded Target Case": the target rests on the worksurface in one of finitely many stable poses, rotated by an
unknown angle about z (discretized into 8 bins). For each (pose, rotation) the footprint is the convex hull of the mesh
vertices projected on the support plane. Its weight is the pose's probability / number of rotations, so the weights of
all footprints sum to 1.

Frames and units: metres. A footprint polygon is expressed relative to the target's *reference point*, the projection
on the plane of the target's centre of mass in that pose; a candidate target location u means "the reference point is
at u". No ROS imports.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import trimesh
from scipy.spatial import ConvexHull


@dataclass(frozen=True)
class Footprint:
    """One (stable pose, z rotation) footprint.

    polygon_xy_m: K x 2 convex polygon (counter-clockwise), metres, relative to the reference point.
    weight: pose probability / num_rotations (all footprints of a target sum to 1).
    """

    polygon_xy_m: np.ndarray
    weight: float
    pose_index: int
    rotation_deg: float


def _stable_poses_static(mesh: trimesh.Trimesh, min_probability: float = 0.0) -> tuple[list[np.ndarray], np.ndarray]:
    """Fallback stable poses without networkx: each convex-hull facet whose plane contains the centre of mass's
    projection is a resting face; its probability is the solid angle it subtends from the centre of mass / 4 pi
    (the quasi-static drop model, without the topple graph). Returns (4x4 transforms that put the face on z = 0, probs).
    """
    hull = mesh.convex_hull
    com = np.asarray(mesh.center_mass if mesh.is_volume else hull.center_mass, dtype=np.float64)
    transforms, probs = [], []
    facets = list(hull.facets) + [[f] for f in range(len(hull.faces)) if not any(f in fs for fs in hull.facets)]
    for faces in facets:
        faces = np.asarray(faces)
        normal = hull.face_normals[faces[0]]
        tris = hull.triangles[faces]  # F x 3 x 3
        # solid angle of the facet's triangles from the com (Van Oosterom & Strackee)
        a, b, c = (tris[:, i] - com for i in range(3))
        na, nb, nc = (np.linalg.norm(v, axis=1) for v in (a, b, c))
        num = np.abs(np.einsum('ij,ij->i', a, np.cross(b, c)))
        den = na * nb * nc + np.einsum('ij,ij->i', a, b) * nc + np.einsum('ij,ij->i', a, c) * nb \
            + np.einsum('ij,ij->i', b, c) * na
        omega = float(np.sum(2.0 * np.arctan2(num, den)))
        # the com must project inside the facet polygon for the face to be stable
        z = -normal
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])  # rows: world axes of the resting frame
        pts2 = (tris.reshape(-1, 3) - com) @ R[:2].T
        com2 = np.zeros(2)
        try:
            hull2 = ConvexHull(pts2)
        except Exception:  # degenerate facet
            continue
        eq = hull2.equations
        if np.any(eq[:, :2] @ com2 + eq[:, 2] > 1e-9):
            continue
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = -R @ com
        plane_z = float(np.min((tris.reshape(-1, 3) @ R.T + T[:3, 3])[:, 2]))
        T[2, 3] -= plane_z
        transforms.append(T)
        probs.append(omega / (4.0 * np.pi))
    probs = np.asarray(probs, dtype=np.float64)
    keep = probs >= min_probability
    return [t for t, k in zip(transforms, keep) if k], probs[keep]


def _footprint_descriptor(verts: np.ndarray, T: np.ndarray) -> tuple[float, float]:
    """(area m^2, perimeter m) of the projected convex hull: invariant to rotation about z."""
    hull = ConvexHull((verts @ T[:3, :3].T)[:, :2])
    return float(hull.volume), float(hull.area)


def _merge_equivalent_poses(mesh: trimesh.Trimesh, transforms: list, probs: np.ndarray,
                            rel_tol: float = 0.02) -> tuple[list, np.ndarray]:
    """Merge stable poses whose footprints agree up to a rotation about z (same hull area and perimeter within
    ``rel_tol``), summing their probabilities; the most probable pose of a group represents it. A body of revolution
    lying on its side (the bulb) has one such pose per facet of its profile: all the same footprint, which the z-rotation
    bins already cover."""
    verts = np.asarray(mesh.convex_hull.vertices, dtype=np.float64)
    reps: list[int] = []
    descs: list[tuple[float, float]] = []
    total: list[float] = []
    for i in np.argsort(-probs, kind='stable'):
        a, per = _footprint_descriptor(verts, transforms[i])
        for g, (ga, gp) in enumerate(descs):
            if abs(a - ga) <= rel_tol * ga and abs(per - gp) <= rel_tol * gp:
                total[g] += float(probs[i])
                break
        else:
            reps.append(int(i))
            descs.append((a, per))
            total.append(float(probs[i]))
    return [transforms[i] for i in reps], np.asarray(total)


def stable_poses(mesh: trimesh.Trimesh, max_poses: int = 8, min_probability: float = 0.01
                 ) -> tuple[list[np.ndarray], np.ndarray]:
    """The target's most probable stable poses: (list of 4x4 T_plane_object, probabilities renormalized to sum 1).

    Uses trimesh's topple-graph computation (needs networkx); falls back to ``_stable_poses_static`` without it.
    Poses with the same footprint up to a z rotation are merged (``_merge_equivalent_poses``); then the ``max_poses``
    most probable with probability >= ``min_probability`` are kept.
    """
    try:
        transforms, probs = trimesh.poses.compute_stable_poses(mesh, n_samples=1, threshold=0.0)
        transforms = list(transforms)
        probs = np.asarray(probs, dtype=np.float64)
    except ImportError:
        transforms, probs = _stable_poses_static(mesh)
    if len(transforms) == 0:
        raise ValueError('target mesh has no stable pose')
    transforms, probs = _merge_equivalent_poses(mesh, transforms, probs)
    order = np.argsort(-probs, kind='stable')
    order = [i for i in order if probs[i] >= min_probability][:max_poses] or [int(order[0])]
    p = probs[order]
    return [np.asarray(transforms[i], dtype=np.float64) for i in order], p / p.sum()


def compute_footprints(mesh: trimesh.Trimesh, num_rotations: int = 8, max_poses: int = 8,
                       min_probability: float = 0.01) -> list[Footprint]:
    """Footprints of every kept stable pose x ``num_rotations`` z rotations (0, 360/n, ... deg); weights sum to 1."""
    transforms, probs = stable_poses(mesh, max_poses, min_probability)
    verts = np.asarray(mesh.convex_hull.vertices, dtype=np.float64)
    com = np.asarray(mesh.center_mass if mesh.is_volume else mesh.convex_hull.center_mass, dtype=np.float64)
    out: list[Footprint] = []
    for k, (T, prob) in enumerate(zip(transforms, probs)):
        rested = verts @ T[:3, :3].T + T[:3, 3]
        ref = (T[:3, :3] @ com + T[:3, 3])[:2]
        xy = rested[:, :2] - ref
        for j in range(num_rotations):
            ang = 2.0 * np.pi * j / num_rotations
            c, s = np.cos(ang), np.sin(ang)
            rot = xy @ np.array([[c, s], [-s, c]])  # rotate each point by +ang about z
            hull = ConvexHull(rot)
            out.append(Footprint(rot[hull.vertices].copy(), float(prob) / num_rotations, k, np.degrees(ang)))
    return out


def footprint_kernel(polygon_xy_m: np.ndarray, resolution_m: float) -> tuple[np.ndarray, tuple[int, int]]:
    """Rasterize a footprint polygon on a support-plane grid of ``resolution_m``.

    Returns (uint8 kernel [iy, ix], 1 where a cell centre lies in the polygon or the polygon touches the cell, and
    the anchor (ax, ay) = the kernel cell of the reference point), ready for ``cv2.dilate(known, kernel, anchor=...)``:
    cv2's dilation sets dst(x) when some kernel cell k has src(x + k - anchor) set, i.e. exactly the positions x at
    which the footprint placed at x overlaps the known region (the Minkowski sum known (+) -footprint).
    """
    poly = np.asarray(polygon_xy_m, dtype=np.float64) / resolution_m  # in cells, reference point at 0
    half = int(np.ceil(np.max(np.abs(poly)) + 0.5))
    size = 2 * half + 1
    kernel = np.zeros((size, size), dtype=np.uint8)
    # cell (ix, iy) of the kernel has its centre at (ix - half, iy - half) cells from the reference point
    pts = np.round((poly + half) * 16).astype(np.int32)  # 4 fractional bits for sub-cell accuracy
    cv2.fillConvexPoly(kernel, pts, 1, lineType=cv2.LINE_8, shift=4)
    kernel[half, half] = 1
    return kernel, (half, half)
