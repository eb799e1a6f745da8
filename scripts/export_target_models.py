#!/usr/bin/env python3
"""Write the robot side's packaged target models, ``avplug_nodes/avplug_nodes/models/<kind>.stl``, from the
simulator's procedural meshes (``sim_bridge.objects``, one file per ``TARGET_KINDS`` entry).

The robot-side packages never import sim_bridge, so the view planner reads its known target's mesh from these files
(``avplug_nodes.target_models``); ``test/sim/test_sim_target_plumbing.py`` checks that every file equals the
simulator's mesh within 0.1 mm, so the two cannot drift. Run it after changing a target in ``objects.py``:

    .venv/bin/python scripts/export_target_models.py           # (re)write the files that differ
    .venv/bin/python scripts/export_target_models.py --check   # exit 1 if any file is missing or differs

Binary STL (float32 triangles, metres, object frame: z up, resting at z = 0), exactly as
``trimesh.exchange.stl.export_stl`` writes it: the same bytes for the same mesh, so unchanged models stay unchanged.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import trimesh

from avplug_nodes.tools.cli import one_line_error

ROOT = Path(__file__).resolve().parents[1]
MODELS_DIR = ROOT / 'avplug_nodes' / 'avplug_nodes' / 'models'


def model_bytes(kind: str) -> bytes:
    """The binary STL of the built-in object ``kind``."""
    from sim_bridge import objects

    return trimesh.exchange.stl.export_stl(objects.object_mesh(kind))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.error = one_line_error('export_target_models.py')  # a bad argument: one line, exit 2
    parser.add_argument('--check', action='store_true', help='only compare; exit 1 if a file is missing or differs')
    parser.add_argument('--out', type=Path, default=MODELS_DIR, help=f'folder (default {MODELS_DIR})')
    args = parser.parse_args(argv)
    from sim_bridge.objects import TARGET_KINDS

    stale = []
    for kind in TARGET_KINDS:
        path = args.out / f'{kind}.stl'
        data = model_bytes(kind)
        if path.is_file() and path.read_bytes() == data:
            print(f'{path}: up to date')
            continue
        stale.append(path)
        if args.check:
            print(f'{path}: {"differs" if path.is_file() else "missing"}')
            continue
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix('.stl.tmp')
        tmp.write_bytes(data)
        tmp.replace(path)
        print(f'{path}: written ({len(data)} bytes)')
    return 1 if (args.check and stale) else 0


if __name__ == '__main__':
    sys.exit(main())
