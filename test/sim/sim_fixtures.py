"""Hand-built scenes for the sim tests (scene files written into a tmp folder)."""
from __future__ import annotations

from pathlib import Path

import trimesh
import yaml


def write_box_stl(folder: Path, name: str, extents) -> Path:
    path = Path(folder) / f'{name}.stl'
    trimesh.creation.box(extents=extents).export(str(path))
    return path


def write_scene_file(folder: Path, objects: list, scene: str = 'tabletop') -> str:
    path = Path(folder) / 'scene.yaml'
    path.write_text(yaml.safe_dump({'scene': scene, 'objects': objects}))
    return str(path)
