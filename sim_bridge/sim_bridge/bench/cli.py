"""`avplug-bench`: one command, one sub-command per benchmark.

Each sub-command lives in its own module exposing ``add_arguments(parser)`` and ``main(args) -> int`` and is imported
only when chosen, so `avplug-bench render` does not pay for numba compiles of the planner. Every benchmark prints its
figures and, as its last stdout line, one JSON object.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from avplug_nodes.tools.cli import one_line_error

SUBCOMMANDS = {
    'render': ('sim_bridge.bench.render_bench', 'RGB + depth + mask rendering at 640x480'),
    'map': ('sim_bridge.bench.map_bench', 'occupancy-map insertion and ray casting, both backends'),
    'grasp': ('sim_bridge.bench.grasp_bench', 'suction grasp planning on a 640x480 frame'),
    'plan': ('sim_bridge.bench.plan_bench', 'AVPLUG view planning on maps from sim scenes'),
    'decode': ('sim_bridge.bench.decode_bench', 'PointCloud2 / Image decoding at 640x480'),
    'ik': ('sim_bridge.bench.arm_bench', 'FetchArm camera-pose IK on the seed view spheres'),
    'rollouts': ('sim_bridge.bench.rollouts', 'Table 4.1 / Fig. 4.2: AVPLUG vs GridSearch rollouts'),
    'solvable': ('sim_bridge.bench.solvable', "which of a rollouts run's misses no lattice view could solve"),
}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = argparse.ArgumentParser(prog='avplug-bench', description=__doc__.splitlines()[0])
    parser.error = one_line_error(parser.prog)  # a bad argument: one line and exit 2, no usage dump
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    sub.required = True
    chosen = argv[0] if argv and argv[0] in SUBCOMMANDS else None
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text)
        p.error = one_line_error(p.prog)  # 'avplug-bench plan: error: ...', every sub-command alike
        p.set_defaults(_module=module_name)
        if name == chosen:
            importlib.import_module(module_name).add_arguments(p)
    args = parser.parse_args(argv)
    return int(importlib.import_module(args._module).main(args) or 0)


if __name__ == '__main__':
    sys.exit(main())
