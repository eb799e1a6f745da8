"""Scene files: a YAML description of a user's own scene (meshes, counts, scale, colour, which one is the target).

Format (``avplug-bench --scene-file FILE``, ``SceneConfig(scene_file=FILE)``, the sim_bridge node's ``scene_file``
parameter)::

    scene: tabletop            # optional: tabletop | counter | physical_counter (fixed bodies and the view sphere);
                               # default: the configured scene
    objects:                   # listed in placement order
      - mesh: meshes/mug.stl   # an OBJ or STL file, relative to this YAML file (or absolute) ...
        scale: 0.001           #   mesh units -> metres (default 1.0)
        rotate_deg: [90, 0, 0] #   optional roll, pitch, yaw (deg, applied first) that puts the mesh in its resting pose
        count: 3               #   how many copies (default 1), placed uniformly on the worksurface, random yaw
        color: [30, 120, 200]  #   RGB 0-255 (default grey)
        mass_kg: 0.2           #   default 0.2
      - builtin: flashlight    # ... or a built-in object: a19_bulb, spiral_bulb, flashlight, fire_extinguisher,
                               #   spray_bottle, mug, cracker_box, mustard_bottle (their own colour, mass and size;
                               #   scale/colour/mass override)
        pose: [0.05, -0.02, 30]          # optional explicit pose: [x, y, yaw_deg] standing on the worksurface,
                                         #   or [x, y, z, roll_deg, pitch_deg, yaw_deg] (dropped from there)
                                         #   (count must be 1; explicit poses are not checked for overlap)
      - builtin: a19_bulb
        target: true           # exactly one entry, with count 1, is the target (red bulb by default); any entry,
                               #   a user mesh too: the benchmark's planner then gets that mesh as its known model
        name: target           # optional instance name (default <kind>_<i>; kind = builtin name or file stem)
    # target: mug              # or, instead of an entry with target: true, a top-level built-in known target
                               #   (a19_bulb | mug | cracker_box | mustard_bottle), placed like the tiers' target
                               #   (the bulb after the listed objects, the others before them)

Each mesh is moved so that its lowest point rests at z = 0 with the centre of its footprint box on the z axis (after
``scale`` and ``rotate_deg``). Collision uses each mesh's convex hull; rendering uses the mesh itself, so it need
not be watertight. Objects without a pose are placed like the built-in tiers: uniform on the 0.4 m x 0.4 m
worksurface, no footprint overlap, then everything settles in pybullet. Same seed -> same scene. Resting pose of an
object without a pose: a built-in without ``rotate_deg`` draws one from its stable-pose distribution like in the tiers
(bulbs, CFLs and flashlights lie on their sides; extinguishers and spray bottles stand); a user mesh, or a built-in
with ``rotate_deg``, rests as the file gives it (``ObjectRequest.rest``).
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np
import trimesh
import yaml

from sim_bridge import objects as objlib
from sim_bridge.scene import SCENES, TARGETS_PLACED_FIRST, ObjectRequest

DEFAULT_COLOR = (160, 160, 160)
DEFAULT_MASS_KG = 0.2
_KEYS = {'mesh', 'builtin', 'scale', 'rotate_deg', 'count', 'color', 'mass_kg', 'pose', 'target', 'name'}


class SceneFileError(ValueError):
    """A scene file that cannot be used; the message names the file and the entry."""


def _normalise(mesh: trimesh.Trimesh, scale: float, rotate_deg) -> trimesh.Trimesh:
    m = mesh.copy()
    if scale != 1.0:
        m.apply_scale(scale)
    if rotate_deg is not None:
        r, p, y = np.radians(np.asarray(rotate_deg, dtype=np.float64).reshape(3))
        m.apply_transform(trimesh.transformations.euler_matrix(r, p, y, 'sxyz'))
    lo, hi = m.bounds
    m.apply_translation([-(lo[0] + hi[0]) / 2.0, -(lo[1] + hi[1]) / 2.0, -lo[2]])
    return m


def _pose(value, where: str):
    v = np.asarray(value, dtype=np.float64).reshape(-1)
    if v.size == 3:
        return v
    if v.size == 6:
        T = trimesh.transformations.euler_matrix(*np.radians(v[3:]), 'sxyz')
        T[:3, 3] = v[:3]
        return T
    raise SceneFileError(f'{where}: pose must be [x, y, yaw_deg] or [x, y, z, roll_deg, pitch_deg, yaw_deg]')


def load_scene_file(path: str) -> tuple[Optional[str], list[ObjectRequest]]:
    """Parse a scene file -> (scene kind or None, object requests). Raises SceneFileError naming what is wrong."""
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise SceneFileError(f'{path}: cannot read scene file: {exc}') from exc
    if not isinstance(doc, dict) or not isinstance(doc.get('objects'), list) or not doc['objects']:
        raise SceneFileError(f'{path}: expected a mapping with a non-empty "objects" list')
    kind = doc.get('scene')
    if kind is not None and kind not in SCENES:
        raise SceneFileError(f'{path}: scene must be one of {SCENES}, got {kind!r}')
    top_target = doc.get('target')
    if top_target is not None and top_target not in objlib.TARGET_KINDS:
        raise SceneFileError(f"{path}: target must be one of {', '.join(objlib.TARGET_KINDS)}, got {top_target!r}")
    requests: list[ObjectRequest] = []
    for i, entry in enumerate(doc['objects']):
        where = f'{path}: objects[{i}]'
        if not isinstance(entry, dict):
            raise SceneFileError(f'{where}: expected a mapping')
        unknown = set(entry) - _KEYS
        if unknown:
            raise SceneFileError(f'{where}: unknown keys {sorted(unknown)}')
        if ('mesh' in entry) == ('builtin' in entry):
            raise SceneFileError(f'{where}: give exactly one of "mesh" or "builtin"')
        try:
            scale = float(entry.get('scale', 1.0))
            count = int(entry.get('count', 1))
            if scale <= 0 or count < 1:
                raise ValueError('scale must be > 0 and count >= 1')
            if 'builtin' in entry:
                name = str(entry['builtin'])
                if name not in objlib.OBJECT_SPECS:
                    raise ValueError(f'unknown builtin {name!r}; choose from {sorted(objlib.OBJECT_SPECS)}')
                spec = objlib.OBJECT_SPECS[name]
                mesh = objlib.object_mesh(name)
                if scale != 1.0 or entry.get('rotate_deg') is not None:
                    mesh = _normalise(mesh, scale, entry.get('rotate_deg'))
                obj_kind, color, mass = name, spec.color_rgb, spec.mass_kg
            else:
                mesh_path = Path(entry['mesh'])
                mesh_path = mesh_path if mesh_path.is_absolute() else p.parent / mesh_path
                if mesh_path.suffix.lower() not in ('.obj', '.stl'):
                    raise ValueError(f'mesh must be an OBJ or STL file, got {mesh_path.name}')
                loaded = trimesh.load(str(mesh_path), force='mesh')
                if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
                    raise ValueError(f'{mesh_path} holds no triangles')
                mesh = _normalise(loaded, scale, entry.get('rotate_deg'))
                obj_kind, color, mass = mesh_path.stem, DEFAULT_COLOR, DEFAULT_MASS_KG
            if 'color' in entry:
                color = tuple(int(v) for v in entry['color'])
                if len(color) != 3 or not all(0 <= v <= 255 for v in color):
                    raise ValueError('color must be three integers 0-255')
            mass = float(entry.get('mass_kg', mass))
            if mass <= 0:
                raise ValueError('mass_kg must be > 0')
            is_target = bool(entry.get('target', False))
            pose = _pose(entry['pose'], where) if 'pose' in entry else None
            if (pose is not None or is_target) and count != 1:
                raise ValueError('an entry with a pose or the target flag needs count 1')
        except SceneFileError:
            raise
        except (ValueError, TypeError, KeyError, OSError) as exc:
            raise SceneFileError(f'{where}: {exc}') from exc
        for k in range(count):
            name = entry.get('name')
            if name is not None and count > 1:
                name = f'{name}_{k}'
            requests.append(ObjectRequest(obj_kind, mesh if k == 0 else mesh.copy(), tuple(color), mass, is_target,
                                          pose, None if name is None else str(name),
                                          rest='given' if entry.get('rotate_deg') is not None else None))
    n_targets = sum(r.is_target for r in requests)
    if top_target is not None:
        if n_targets:
            raise SceneFileError(f'{path}: give the target either as the top-level "target: {top_target}" or as an '
                                 f'entry with target: true, not both')
        spec = objlib.OBJECT_SPECS[top_target]
        req = ObjectRequest(top_target, objlib.object_mesh(top_target), spec.color_rgb, spec.mass_kg, True, None,
                            'target')
        # placed like the tiers' target: the bulb after the listed objects, the larger targets before them
        requests = [req] + requests if top_target in TARGETS_PLACED_FIRST else requests + [req]
        n_targets = 1
    if n_targets != 1:
        raise SceneFileError(f'{path}: exactly one object must have target: true (found {n_targets})')
    return kind, requests
