"""Compile the numba kernels once, into the on-disk cache every later process loads them from.

The kernels (``avplug_nodes.core.occupancy_map``, ``avplug_nodes.core.suction_grasp``,
``avplug_nodes.core.workcell``, ``sim_bridge.camera``, ``sim_bridge.sensing``) are ``@numba.njit(cache=True)``: the
first process that calls one compiles it and writes it to the cache (``$NUMBA_CACHE_DIR``; ``ros_ws/run_graph.sh``
and the test suite use ``<repo>/.numba_cache``). On a fresh checkout every process that starts before the cache is
written compiles for itself: a graph episode costs 26 CPU-s cold against 15 warm on this machine (``run_graph.sh``
with an empty ``NUMBA_CACHE_DIR``, 2026-12-18), and the suite starts dozens of such processes at once.
``scripts/bootstrap.sh`` runs this module after installing the packages, a build step like byte-compilation.

What it runs: short in-process episodes with the ideal sensor (the robot-side planarity grasp planner with its map
checks, the HSV detector, the map, the renderer) on the tabletop and on the counter (whose cabinet blocks sweeps, the
path that tests one obstacle against the remaining candidates), and one with realistic sensing and the Fetch-like arm,
so the kernels are compiled for the argument types the nodes and the benchmark pass them; then the map's
multi-threaded kernels, the projector-shadow rule and the view planner's tool test (options no episode here
uses). Last, every kernel of those modules must hold a compiled signature, in this process or in the on-disk cache
(``uncompiled_kernels``): a kernel added without a warm-up here fails the bootstrap instead of being compiled by
each of the suite's processes that meets it first (a fresh clone's suite compiled five such kernels and signatures,
2026-12-18). ``python -m sim_bridge.warm_jit``;
exit 0, or 1 with the reason when an episode crashed or a kernel was left cold (the cache then holds what compiled).
"""
from __future__ import annotations

import sys
import time

# (scene, sensing, arm): the two sensor models select different kernels (sim_bridge.sensing only for realistic)
WARM_EPISODES = (('tabletop', 'ideal', 'floating'), ('counter', 'ideal', 'floating'),
                 ('tabletop', 'realistic', 'fetch'))
# the modules whose @numba.njit(cache=True) kernels the nodes, the benchmark and the suite call
KERNEL_MODULES = ('avplug_nodes.core.occupancy_map', 'avplug_nodes.core.suction_grasp', 'avplug_nodes.core.workcell',
                  'sim_bridge.camera', 'sim_bridge.sensing')
WARM_MAX_STEPS = 3  # every kernel runs within the first steps (uncompiled_kernels checks); more only repeat them


def _warm_parallel_map_kernels() -> None:
    """The map's multi-threaded carving and ray casting, which take over from ``PARALLEL_MIN_RAYS`` rays when numba
    has more than one thread (the episodes above stay below it)."""
    import numpy as np

    from avplug_nodes.core import occupancy_map as om

    if om.numba.get_num_threads() < 2:
        return
    rng = np.random.default_rng(0)
    n = om.PARALLEL_MIN_RAYS + 1000
    occ = om.OccupancyMap(bounds_min_m=(-0.2, -0.2, -0.01), bounds_max_m=(0.2, 0.2, 0.2), resolution_m=0.002)
    occ.insert_scan(rng.uniform((-0.2, -0.2, 0.0), (0.2, 0.2, 0.01), size=(n, 3)), (0.0, 0.0, 0.5))
    occ.raycast(rng.uniform(-0.1, 0.1, size=(n, 3)), rng.normal(size=(n, 3)), 0.3)


def _warm_projector_shadow_rule() -> None:
    """``no_return_explain: shadow`` (the grasp planner's option, off by default): its row scan."""
    import numpy as np

    from avplug_nodes.core.suction_grasp import unexplained_no_return

    depth = np.full((48, 64), 0.8, dtype=np.float32)
    depth[:, 20:30] = np.nan
    unexplained_no_return(depth, 525.0)


def _warm_tool_check() -> None:
    """The view planner's ``graspability_tool_check`` (off by default): K approach sweeps in one call."""
    import numpy as np

    from avplug_nodes.core.suction_grasp import DEFAULT_GRIPPER, PointBlocks

    blocks = PointBlocks.build(np.random.default_rng(0).uniform(-0.1, 0.1, (64, 3)))
    DEFAULT_GRIPPER.approaches_touch(blocks, np.zeros((2, 3)), np.stack([np.eye(3)] * 2), np.array([0.1, 0.2]),
                                     0.01, -0.005)


def _cached_on_disk(kernel) -> bool:
    """True when numba's on-disk cache holds a compiled overload of ``kernel`` for its current source.

    A kernel called only from other kernels is compiled in a process only when its caller is: when the caller is
    loaded from the cache, the callee stays without a signature in that process although the cache holds it (its
    index was written when the caller was compiled). Without this test a second bootstrap on a warm cache (after a
    change to a setup file, say) named four such kernels cold and failed. numba keeps no public API for the
    question: its cache index loader (which drops an index whose source stamp is stale) answers it, and on any error
    the kernel counts as not cached."""
    try:
        return bool(kernel._cache._cache_file._load_index())
    except Exception:  # noqa: BLE001 — a numba without these internals: the in-process signatures decide alone
        return False


def uncompiled_kernels(modules=KERNEL_MODULES) -> list[str]:
    """'module.function' of every numba kernel in ``modules`` with no compiled signature in this process and none
    in the on-disk cache (kernels marked ``inline='always'`` are compiled into their callers and never on their
    own)."""
    import importlib

    from numba.core.registry import CPUDispatcher

    cold = []
    for name in modules:
        module = importlib.import_module(name)
        for attr, obj in vars(module).items():
            if (isinstance(obj, CPUDispatcher) and obj.__module__ == name
                    and obj.targetoptions.get('inline', 'never') != 'always' and not obj.signatures
                    and not _cached_on_disk(obj)):
                cold.append(f'{name}.{attr}')
    return cold


def main(argv=None) -> int:
    from sim_bridge.inprocess import RolloutConfig, run_rollout_safe

    t0 = time.monotonic()
    for scene, sensing, arm in WARM_EPISODES:
        record = run_rollout_safe(RolloutConfig(scene, 1, 'avplug', seed=0, max_steps=WARM_MAX_STEPS,
                                                detector='hsv', oracle='planarity', sensing=sensing, arm=arm))
        if str(record.get('failure') or '').startswith('crash'):
            print(f'warm_jit: the {scene} {sensing} episode crashed: {record["failure"]}', file=sys.stderr)
            return 1
    _warm_parallel_map_kernels()
    _warm_projector_shadow_rule()
    _warm_tool_check()
    cold = uncompiled_kernels()
    if cold:
        print(f'warm_jit: no warm-up compiled {", ".join(cold)}: add one (sim_bridge/sim_bridge/warm_jit.py)',
              file=sys.stderr)
        return 1
    print(f'warm_jit: numba kernels compiled and cached in {time.monotonic() - t0:.0f} s', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
