"""How a rigid object can rest on the worksurface: its stable poses and their probabilities (ROS-free).

The ONE function both sides use: the simulator draws each object's resting pose from it (``sim_bridge.scene``) and
the planner builds the target's footprint prior from it (``target_footprints``), so the prior matches what the
simulator puts down.

Model: the quasi-static drop model of trimesh's ``compute_stable_poses`` (a topple graph over the convex hull's
faces; a pose's probability is the share of orientations that end resting on it), on the object's **collision
hull** with the hull's centre of mass at uniform density — the body pybullet simulates. One centre-of-mass sample,
no noise: deterministic. Without networkx (the topple graph) a static fallback is used: every hull facet under which
the centre of mass projects is a resting face, with the solid angle it subtends from the centre of mass / 4 pi.

Frames: each transform is T_plane_object (4 x 4, metres): it puts the mesh's lowest hull point on z = 0 and the
centre of mass above the origin (x = y = 0, the object's *reference point* on the plane).

Cache: the drop model's raw poses per mesh, in memory and on disk (``mesh_cache.cache_folder('stable_poses')``; key =
the mesh digest, the trimesh version, whether networkx is there, the format version): the topple graph of a standing
object's hull costs ~0.5 CPU-s, and every simulator, benchmark worker and planner process needs the poses of the same
few meshes.
"""
from __future__ import annotations

import hashlib
import importlib.util
import logging
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from avplug_nodes.core.mesh_cache import BoundedCache, cache_folder, mesh_digest, write_npz_atomic

LOG = logging.getLogger(__name__)
CACHE_FORMAT_VERSION = 1
_RAW_CACHE: BoundedCache[tuple[np.ndarray, np.ndarray]] = BoundedCache(64)


@dataclass(frozen=True)
class StablePoses:
    """transforms: P x 4 x 4 T_plane_object; probabilities: P, summing to 1, most probable first."""

    transforms: np.ndarray
    probabilities: np.ndarray


def collision_com(mesh: trimesh.Trimesh) -> np.ndarray:
    """Centre of mass (object frame, metres) of the body the simulator simulates: the convex hull, uniform density."""
    hull = mesh.convex_hull
    return np.asarray(hull.center_mass if hull.is_volume else mesh.bounds.mean(axis=0), dtype=np.float64)


def _static_drop_poses(hull: trimesh.Trimesh, com: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fallback without networkx (module docstring): (P x 4 x 4 transforms putting a facet on z = 0, probabilities)."""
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
        z = -normal
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])  # rows: world axes of the resting frame
        try:
            hull2 = ConvexHull((tris.reshape(-1, 3) - com) @ R[:2].T)
        except Exception:  # noqa: BLE001 — a degenerate facet rests nothing
            continue
        if np.any(hull2.equations[:, 2] > 1e-9):  # the com must project inside the facet polygon
            continue
        T = np.eye(4)
        T[:3, :3] = R
        transforms.append(T)
        probs.append(omega / (4.0 * np.pi))
    return np.asarray(transforms, dtype=np.float64).reshape(-1, 4, 4), np.asarray(probs, dtype=np.float64)


def _networkx_available() -> bool:
    """Whether trimesh's topple graph can run (it imports networkx), i.e. which of the two models gives the poses."""
    return importlib.util.find_spec('networkx') is not None


def _compute_drop_model_poses(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    hull = mesh.convex_hull
    com = collision_com(mesh)
    try:
        raw_T, raw_p = trimesh.poses.compute_stable_poses(hull, center_mass=com, n_samples=1, threshold=0.0)
        return (np.asarray(raw_T, dtype=np.float64).reshape(-1, 4, 4),
                np.asarray(raw_p, dtype=np.float64).reshape(-1))
    except ImportError:
        return _static_drop_poses(hull, com)


def _cache_key(mesh: trimesh.Trimesh) -> str:
    h = hashlib.blake2b(digest_size=16)
    h.update(repr((mesh_digest(mesh), trimesh.__version__, _networkx_available(), CACHE_FORMAT_VERSION)).encode())
    return h.hexdigest()


def _load_checked(path, key: str) -> tuple[np.ndarray, np.ndarray]:
    """The raw poses in ``path``; raises unless the key, the format and the arrays check out."""
    with np.load(path, allow_pickle=False) as data:
        key_ok = str(data['key']) == key and int(data['format']) == CACHE_FORMAT_VERSION
        transforms, probabilities = np.array(data['transforms']), np.array(data['probabilities'])
    if not key_ok:
        raise ValueError('key or format version does not match')
    if (transforms.dtype != np.float64 or probabilities.dtype != np.float64 or transforms.ndim != 3
            or transforms.shape[1:] != (4, 4) or probabilities.shape != (len(transforms),)
            or not np.all(np.isfinite(transforms)) or not np.all(np.isfinite(probabilities))
            or np.any(probabilities < 0.0)):
        raise ValueError('arrays of the wrong shape, type or values')
    return transforms, probabilities


def raw_drop_poses(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """(P x 4 x 4 transforms, P probabilities) of the drop model on the collision hull, unfiltered and as computed
    (before the placement of ``stable_poses``): from memory, else from a valid cache file, else computed and
    written (module docstring). Read-only arrays."""
    key = _cache_key(mesh)

    def load_or_compute() -> tuple[np.ndarray, np.ndarray]:
        path = cache_folder('stable_poses') / f'{key}.npz'
        if path.exists():
            try:
                return _frozen(*_load_checked(path, key))
            except Exception as exc:  # noqa: BLE001 — an unreadable or foreign file is recomputed, never trusted
                LOG.warning('stable-pose cache file %s rejected (%s); recomputing', path, exc)
        transforms, probabilities = _compute_drop_model_poses(mesh)
        try:
            write_npz_atomic(path, {'transforms': transforms, 'probabilities': probabilities,
                                    'key': np.array(key), 'format': np.int64(CACHE_FORMAT_VERSION)})
        except OSError as exc:
            LOG.warning('stable-pose cache file %s not written (%s)', path, exc)
        return _frozen(transforms, probabilities)

    return _RAW_CACHE.get(key, load_or_compute)


def _frozen(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    for a in arrays:
        a.setflags(write=False)
    return arrays


def stable_poses(mesh: trimesh.Trimesh, min_probability: float = 1e-4) -> StablePoses:
    """The object's stable poses (module docstring); poses rarer than ``min_probability`` (numerical slivers of the
    hull) are dropped and the rest renormalized. ValueError when none is left."""
    hull = mesh.convex_hull
    com = collision_com(mesh)
    raw_T, raw_p = raw_drop_poses(mesh)
    keep = raw_p >= min_probability
    if not np.any(keep):
        raise ValueError('mesh has no stable pose')
    transforms, probs = raw_T[keep].copy(), raw_p[keep]
    hull_verts = np.asarray(hull.vertices, dtype=np.float64)
    for T in transforms:  # reference point (the com) above the origin, lowest hull point on z = 0
        posed = hull_verts @ T[:3, :3].T + T[:3, 3]
        c = T[:3, :3] @ com + T[:3, 3]
        T[:3, 3] -= (c[0], c[1], float(posed[:, 2].min()))
    order = np.argsort(-probs, kind='stable')
    return StablePoses(transforms[order], probs[order] / probs.sum())
