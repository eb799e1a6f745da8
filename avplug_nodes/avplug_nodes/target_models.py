"""The known targets' packaged models (ROS-free): ``avplug_nodes/models/<name>.stl``, one per target the simulator
can place (``sim_bridge.objects.TARGET_KINDS``; this package never imports sim_bridge, so the names are listed here
and a test checks both lists and every file against the simulator's mesh, within 0.1 mm).

* ``a19_bulb``: the seed's A19 bulb (60 mm x 110 mm);
* ``mug``: an 11 oz ceramic mug with a handle (82 mm x 95 mm);
* ``cracker_box``: the YCB cracker box (158 x 60 x 210 mm);
* ``mustard_bottle``: the YCB mustard bottle (85 x 50 mm oval, 190 mm with its cap).

Files: binary STL, metres, object frame (z up, resting at z = 0), written by ``scripts/export_target_models.py``.
The view planner node's ``target`` parameter names one; ``target_mesh_path`` takes any other mesh file instead.
"""
from __future__ import annotations

from pathlib import Path

MODELS_DIR = Path(__file__).resolve().parent / 'models'
PACKAGED_TARGETS = ('a19_bulb', 'mug', 'cracker_box', 'mustard_bottle')
DEFAULT_TARGET = 'a19_bulb'


def model_path(name: str) -> Path:
    """The packaged model file of target ``name``; ValueError naming the packaged targets otherwise."""
    if name not in PACKAGED_TARGETS:
        raise ValueError(f"target must be one of {', '.join(PACKAGED_TARGETS)}, got {name!r}")
    return MODELS_DIR / f'{name}.stl'


def load_mesh(path: str | Path):
    """A mesh file (STL / OBJ) as one trimesh.Trimesh; FileNotFoundError when there is none."""
    import trimesh

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f'target mesh {str(p)!r} not found')
    return trimesh.load(str(p), force='mesh')


def load_target_model(name: str = DEFAULT_TARGET):
    """The packaged model of target ``name`` (trimesh.Trimesh, object frame, metres)."""
    return load_mesh(model_path(name))
