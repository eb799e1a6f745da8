"""`avplug-bench rollouts`: the seed's Table 4.1 and Fig. 4.2 — AVPLUG against GridSearch, Random and NBV over seeded
sim scenes, on the seed's protocol.

For every configuration (target x scene x tier x policy) it runs N rollouts of ``sim_bridge.inprocess.run_rollouts``
(the same episode loop and cores the ROS graph runs, in-process), then writes

* ``DIR/results.json``: ``{"rollouts": [record, ...], "probes": [...], "summary": {"configs": [row, ...],
  "difficulty": [...], ...}}`` (CONTRACT.md; a record is documented in ``sim_bridge.inprocess``, a row in
  ``report_table.summarize``);
* ``DIR/table.md``: success (the target came out) first, the seed's found rate beside it, Table 4.1's median and
  IQR of steps and distance, the paired Wilcoxon p-value of AVPLUG against each baseline, plan time; then the
  difficulty of each configuration (target fully occluded at start, lattice views with a grasp). Also printed.
* ``DIR/steps.png``, ``DIR/distance.png``: Fig. 4.2-style box plots.

Oracle (``--oracle``): ``dexnet3`` (default, the seed's simulation protocol: ``sim_bridge.grasp_oracle``) or
``planarity`` (the robot-side planner decides); the start views are rejection-sampled with the same oracle.

Difficulty probes: for the first ``--probe-scenes`` scenes of each (scene, tier), every ``--probe-stride``-th view of
the GridSearch lattice is rendered and the oracle asked whether the target is graspable from it
(``probe_lattice``); they run as tasks beside the rollouts.

Targets (``--target a19_bulb|mug|cracker_box|mustard_bottle|all``, default ``a19_bulb``, the seed's): the tiers' known
target (``sim_bridge.objects.TARGET_KINDS``); the planner gets its mesh. ``all`` runs each target as its own
configurations, like ``--scene all``. A scene file names its own target (an entry with ``target: true`` or a top-level
``target:``), so ``--target`` does not go with ``--scene-file``; its records carry the file's target kind.

Reproducibility: rollout i of (scene, tier) gets the scene seed ``rollout_seed(S, scene, tier, i)``, the same for every
policy and every target, so all policies face the same scenes and initial views (the p-values pair them); a target's
scene and its start view (sampled for it) follow from that seed. The bulb's scenes and start views are those from
before targets existed. One task per scene and target
(``group_tasks``): its worker builds the scene and samples the start view once, then runs each policy from that same
checkpointed state (``inprocess.run_rollouts``), so the records (all but wall-clock timings) are identical whatever
``--jobs``, ``--backend`` or ``--policy`` subset.

Crashes: an exception inside a rollout is recorded as a failed record (``failure = "crash: <Type>: <message>"``);
a worker process that dies (segfault, ``os._exit``) is recorded, for every config of its task, as ``failure =
"crash: worker process died (exit code N)"`` and replaced; nothing is lost. Test hook: ``--inject-failure
I[:raise|:move|:exit|:sigint]`` makes rollout index I of every configuration raise after its scene is built
(``raise``, the default), raise from its first move inside the episode loop (``move``), hard-exit its worker process
there (``exit``), or send the benchmark SIGINT there (``sigint``: a Ctrl-C mid-rollout, after which the benchmark
writes what it finished and exits 0); it exists for the tests, never use it for figures.

Planner parameters: ``--planner-param KEY=VALUE`` (repeatable) overrides one ``AvplugParams`` field for every
rollout (e.g. ``occlusion_aware_gain=false`` for the seed's plain gain, ``target_views=false
min_revisit_angle_deg=0`` for the seed's plain candidates); the value takes the field's type, the set is validated
like the planner does, a bad key or value exits 2 with one line; the overrides are recorded in ``summary
.planner_params`` and in the table header.

Backends: ``local`` (default) runs ``--jobs`` spawned worker processes (``--jobs 0`` runs in this process, for
debugging); ``ray`` submits the same rollout function as Ray tasks to ``ray.init(address=--address)`` (a local Ray
instance without ``--address``).
"""
from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import signal
import sys
import time
import zlib
from collections import deque
from pathlib import Path
from typing import Callable, Iterator, Optional

import numpy as np

from avplug_nodes import shutdown
from avplug_nodes.tools.cli import int_at_least

SCENES = ('tabletop', 'counter')
TIERS = (1, 2, 3)
TARGETS = ('a19_bulb', 'mug', 'cracker_box', 'mustard_bottle')  # sim_bridge.objects.TARGET_KINDS (a test checks)
DEFAULT_TARGET = 'a19_bulb'
POLICIES = ('avplug', 'gridsearch', 'random', 'nbv')  # avplug_nodes.core.policies.POLICIES
TABLE_POLICY_ORDER = ('gridsearch', 'random', 'nbv', 'avplug')
ORACLES = ('dexnet3', 'planarity')
PROBE_STRIDE = 5  # default --probe-stride: every 5th lattice view is probed for the difficulty table


def rollout_seed(base_seed: int, scene: str, tier: int, index: int) -> int:
    """Scene seed of rollout ``index`` of (scene, tier): a stable hash of the four (policy-independent, 31-bit)."""
    ss = np.random.SeedSequence([int(base_seed) & 0xFFFFFFFF, zlib.crc32(scene.encode()), int(tier), int(index)])
    return int(ss.generate_state(1, dtype=np.uint32)[0] & 0x7FFFFFFF)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--scene', default='all', choices=SCENES + ('all',))
    parser.add_argument('--tier', default='all', choices=[str(t) for t in TIERS] + ['all'])
    parser.add_argument('--policy', default='all', choices=POLICIES + ('all',))
    parser.add_argument('--target', default=None, choices=TARGETS + ('all',),
                        help=f"the tiers' known target (default {DEFAULT_TARGET}, the seed's); 'all' runs each as its "
                             'own configurations; not with --scene-file (the file names its target)')
    parser.add_argument('--rollouts', type=int_at_least(1), default=6,
                        help='rollouts per configuration (the seed: 100)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--jobs', type=int_at_least(0), default=max(1, os.cpu_count() or 1),
                        help='parallel worker processes (0: run in this process)')
    parser.add_argument('--out', default='bench_out', help='output folder')
    parser.add_argument('--scene-file', default=None, help='a user scene file (see README), used for every config')
    parser.add_argument('--max-steps', type=int_at_least(1), default=212, help='horizon H (the seed: 212)')
    parser.add_argument('--oracle', default=None, choices=ORACLES,
                        help="who decides graspability: the seed's Dex-Net 3.0 oracle (default) or the planarity "
                             'planner')
    parser.add_argument('--probe-scenes', type=int_at_least(0), default=3,
                        help='scenes per (scene, tier) whose lattice is probed for the difficulty table (0: none)')
    parser.add_argument('--probe-stride', type=int_at_least(1), default=PROBE_STRIDE,
                        help=f'probe every N-th GridSearch lattice view (default {PROBE_STRIDE})')
    parser.add_argument('--detector', default=None, choices=('ground_truth', 'hsv'),
                        help="target detection (default: ground_truth; hsv with --sensing realistic)")
    parser.add_argument('--sensing', default='ideal', choices=('ideal', 'realistic'),
                        help='the simulated sensor: ideal, or realistic (structured-light depth noise, holes and '
                             'quantization, varied lighting; sim_bridge.sensing), which also means the HSV detector '
                             'and the planarity planner on the perceived frames decide: --oracle planarity')
    parser.add_argument('--arm', default='floating', choices=('floating', 'fetch'),
                        help="the seed's floating camera, or the Fetch-like arm whose IK refuses unreachable views")
    parser.add_argument('--no-execute', action='store_true', help='skip grasp execution and extraction')
    parser.add_argument('--backend', default='local', choices=('local', 'ray'))
    parser.add_argument('--address', default=None, help='Ray cluster address (with --backend ray)')
    parser.add_argument('--planner-param', action='append', default=[], metavar='KEY=VALUE',
                        help='an AvplugParams override (repeatable), e.g. occlusion_aware_gain=false')
    parser.add_argument('--grasp-param', action='append', default=[], metavar='KEY=VALUE',
                        help='a SuctionGraspParams override of the planarity planner (repeatable), e.g. '
                             'check_map=false or workcell=none')
    parser.add_argument('--episode-param', action='append', default=[], metavar='KEY=VALUE',
                        help='an ExecutiveParams override (repeatable), e.g. resolution_partial_m=0.02')
    parser.add_argument('--inject-failure', default=None, metavar='I[:raise|:move|:exit|:sigint]',
                        help='TEST HOOK: rollout index I of every config crashes (see the module docstring)')


def _parse_inject(spec: Optional[str]) -> tuple[Optional[int], str]:
    if spec is None:
        return None, 'raise'
    from sim_bridge.inprocess import INJECT_FAILURES

    index_text, _, mode = spec.partition(':')
    mode = mode or 'raise'
    if not index_text.isdigit() or mode not in INJECT_FAILURES:
        modes = ', '.join(f'I:{m}' for m in INJECT_FAILURES[:-1]) + f' or I:{INJECT_FAILURES[-1]}'
        raise ValueError(f'--inject-failure must be I, {modes} (I >= 0), got {spec!r}')
    return int(index_text), mode


def parse_overrides(cls: type, specs: list[str], flag: str) -> dict:
    """``KEY=VALUE`` strings -> overrides of the frozen dataclass ``cls``, each value converted to the field's type
    (bool: true/false, 1/0, yes/no, on/off) and the whole set validated by building ``cls`` (its own checks).
    ValueError with one line otherwise."""
    import dataclasses

    fields = {f.name: f for f in dataclasses.fields(cls)}
    defaults = cls()
    out: dict = {}
    for spec in specs or []:
        key, sep, text = spec.partition('=')
        key, text = key.strip(), text.strip()
        if not sep or not key:
            raise ValueError(f'{flag} must be KEY=VALUE, got {spec!r}')
        if key not in fields:
            raise ValueError(f'{flag}: unknown {cls.__name__} key {key!r} (known: {", ".join(sorted(fields))})')
        kind = type(getattr(defaults, key))
        if kind is bool:
            low = text.lower()
            if low not in ('true', 'false', '1', '0', 'yes', 'no', 'on', 'off'):
                raise ValueError(f'{flag} {key} needs a boolean (true/false), got {text!r}')
            value = low in ('true', '1', 'yes', 'on')
        elif kind is str:
            value = text
        else:
            try:
                value = kind(text) if kind is not int else int(text, 10)
            except ValueError:
                raise ValueError(f'{flag} {key} needs a{"n" if kind is int else ""} '
                                 f'{kind.__name__}, got {text!r}') from None
        out[key] = value
    cls(**out)  # ParamError (a ValueError) naming the out-of-range field
    return out


def parse_planner_params(specs: list[str]) -> dict:
    """``--planner-param`` overrides of ``AvplugParams``."""
    from avplug_nodes.core.view_planner import AvplugParams

    return parse_overrides(AvplugParams, specs, '--planner-param')


def parse_grasp_params(specs: list[str]) -> dict:
    """``--grasp-param`` overrides of ``SuctionGraspParams`` (the planarity planner: oracle planarity / realistic)."""
    from avplug_nodes.core.suction_grasp import SuctionGraspParams

    return parse_overrides(SuctionGraspParams, specs, '--grasp-param')


def parse_episode_params(specs: list[str]) -> dict:
    """``--episode-param`` overrides of ``ExecutiveParams`` (e.g. the resolution rule's resolutions)."""
    from avplug_nodes.core.episode import ExecutiveParams

    return parse_overrides(ExecutiveParams, specs, '--episode-param')


def targets_of(args: argparse.Namespace) -> tuple[str, ...]:
    """The targets to run: ``--target`` (None: the default; 'all': every one), or with ``--scene-file`` the kind of
    the file's target (``args.scene_file_target``, set by ``main``; the bulb if not set)."""
    if args.scene_file is not None:
        return (getattr(args, 'scene_file_target', None) or DEFAULT_TARGET,)
    target = getattr(args, 'target', None) or DEFAULT_TARGET
    return TARGETS if target == 'all' else (target,)


def build_configs(args: argparse.Namespace) -> list[dict]:
    """The rollout configs (plain dicts of RolloutConfig fields), configuration-major, in table order."""
    targets = targets_of(args)
    scenes = SCENES if args.scene == 'all' else (args.scene,)
    tiers = TIERS if args.tier == 'all' else (int(args.tier),)
    policies = TABLE_POLICY_ORDER if args.policy == 'all' else (args.policy,)
    inject_index, inject_mode = _parse_inject(args.inject_failure)
    planner_params = parse_planner_params(getattr(args, 'planner_param', []))
    episode_params = parse_episode_params(getattr(args, 'episode_param', []))
    grasp_params = parse_grasp_params(getattr(args, 'grasp_param', []))
    configs = []
    for target, scene, tier, policy in itertools.product(targets, scenes, tiers, policies):
        for i in range(args.rollouts):
            configs.append({
                'scene': scene, 'tier': tier, 'target': target, 'policy': policy,
                'seed': rollout_seed(args.seed, scene, tier, i), 'index': i,
                'scene_file': args.scene_file, 'max_steps': args.max_steps, 'oracle': args.oracle,
                'detector': args.detector, 'execute_grasp': not args.no_execute,
                'sensing': args.sensing, 'arm': args.arm,
                'inject_failure': inject_mode if inject_index == i else None,
                'planner_params': dict(planner_params), 'episode_params': dict(episode_params),
                'grasp_params': dict(grasp_params),
            })
    return configs


def build_probes(args: argparse.Namespace) -> list[dict]:
    """The difficulty probes: one per (target, scene, tier) x the first ``--probe-scenes`` rollout seeds."""
    if args.scene_file is not None:
        return []
    scenes = SCENES if args.scene == 'all' else (args.scene,)
    tiers = TIERS if args.tier == 'all' else (int(args.tier),)
    return [{'probe': 'lattice', 'scene': scene, 'tier': tier, 'target': target,
             'seed': rollout_seed(args.seed, scene, tier, i), 'index': i, 'oracle': args.oracle,
             'sensing': args.sensing, 'detector': args.detector,
             'grasp_params': parse_grasp_params(getattr(args, 'grasp_param', [])),
             'stride': int(getattr(args, 'probe_stride', PROBE_STRIDE))}
            for target in targets_of(args) for scene in scenes for tier in tiers
            for i in range(min(args.probe_scenes, args.rollouts))]


def aim_through(camera_m: np.ndarray, point_m: np.ndarray, sphere) -> np.ndarray:
    """The look-at point on the worksurface (z = 0: views look at the support plane, ``SimWorld.check_view``) whose
    optical axis from ``camera_m`` passes through ``point_m``; where that line meets the plane off the worksurface,
    or not in front of the camera, the point below ``point_m`` (world frame, metres)."""
    d = np.asarray(point_m, dtype=np.float64) - camera_m
    below = np.array([point_m[0], point_m[1], 0.0])
    if d[2] >= -1e-9:
        return below
    c = camera_m + (-camera_m[2] / d[2]) * d
    c[2] = 0.0
    return c if bool(sphere.on_worksurface(c)) else below


def position_poses(view, target_centre_m: np.ndarray, sphere) -> tuple:
    """The two poses the solvable probe tries at a lattice position: the lattice ``view`` itself (looking at the
    worksurface centre, GridSearch's view) and the same camera position looking through the target's true centre
    (``aim_through``; the best a policy that aims at the target could do from there)."""
    from avplug_nodes.core.sphere import View

    return view, View.from_arrays(view.p, aim_through(view.p, target_centre_m, sphere))


@contextlib.contextmanager
def judged_world(probe: dict) -> Iterator[tuple]:
    """(world, judge) for a probe dict (``scene``, ``tier``, ``seed``, ``oracle``; optional ``target``, ``sensing``,
    ``detector``, ``arm``, ``grasp_params``): the scene built as the benchmark builds it, and the judge an episode's
    first grasp plan from a frame would be (``inprocess.first_frame_judge``: the probe's oracle, sensing, detector and
    grasp parameters, the map of that one frame). The world is closed on leaving."""
    from sim_bridge.grasp_oracle import SimGraspOracle
    from sim_bridge.inprocess import RolloutConfig, first_frame_judge
    from sim_bridge.robot_side import robot_grasp_params
    from sim_bridge.world import SceneConfig, SimWorld

    sensing = probe.get('sensing', 'ideal')
    world = SimWorld(SceneConfig(probe['scene'], probe['tier'], probe['seed'], sensing=sensing,
                                 target=probe.get('target', DEFAULT_TARGET), arm_mode=probe.get('arm', 'floating')))
    try:
        oracle = SimGraspOracle(world, probe['oracle'], planarity=robot_grasp_params(
            world.scene.scene_kind, sensing, probe.get('grasp_params')))
        cfg = RolloutConfig(probe['scene'], probe['tier'], 'gridsearch', probe['seed'], oracle=probe['oracle'],
                            sensing=sensing, detector=probe.get('detector', 'ground_truth'))
        yield world, first_frame_judge(oracle, cfg)
    finally:
        world.close()


def probe_lattice(probe: dict) -> dict:
    """Render every ``stride``-th (default ``PROBE_STRIDE``) GridSearch lattice view of the probe's scene and ask the
    oracle as an episode's first grasp plan from that view would (``inprocess.first_frame_judge``: the rollouts'
    detector and planner settings, the map of that one frame); the result has ``graspable_fraction`` (or
    ``failure``). With ``stop_at_first`` (``avplug-bench solvable``) it stops at the first graspable view, in the
    lattice's raster order, trying each lattice position looking at the worksurface centre and then at the target's
    true centre, and has instead ``solvable`` (from some position a pose the camera can take is graspable; with
    ``arm: fetch`` the IK must reach it), ``first_graspable_view`` (the position's index in the probed list, or
    None), ``views_probed`` (positions) and ``poses_refused``. ``draws`` (default 1) frames are judged per pose, each
    a fresh draw of a realistic sensor's noise (the scene's frame stream runs on), and a pose is graspable when any
    of them is."""
    from avplug_nodes.core.grid_search import GridSearchPlanner

    t0 = time.perf_counter()
    out = dict(probe)
    with judged_world(probe) as (world, judge):
        if not world.scene.settled:
            out['failure'] = 'scene did not settle'
            return out
        views = GridSearchPlanner(world.sphere).grid_views()[::int(probe.get('stride', PROBE_STRIDE))]
        if probe.get('stop_at_first'):
            # each lattice position twice (``position_poses``); only poses the camera can take count: free of the
            # scene, reachable by the run's arm (``SimWorld.move_to``)
            centre_m = world.target_centre_m()
            draws = int(probe.get('draws', 1))
            refused = 0

            def graspable_from(v) -> bool:
                nonlocal refused
                for pose in position_poses(v, centre_m, world.sphere):
                    if not world.move_to(pose).ok:
                        refused += 1
                    elif any(judge(world.render(pose)) for _ in range(draws)):
                        return True
                return False

            first = next((i for i, v in enumerate(views) if graspable_from(v)), None)
            out.update(views=len(views), solvable=first is not None, first_graspable_view=first,
                       views_probed=len(views) if first is None else first + 1, poses_refused=refused)
        else:
            graspable = [judge(world.render(v)) for v in views]
            out.update(views=len(views), graspable=int(sum(graspable)),
                       graspable_fraction=float(np.mean(graspable)) if views else None)
    out['wall_s'] = time.perf_counter() - t0
    return out


def group_tasks(configs: list[dict]) -> list[dict]:
    """One task per scene — (target, scene, tier, rollout index) — holding every policy's config of it, in config
    order: the worker builds the scene and samples its start view once and runs each policy from that state
    (``inprocess.run_rollouts``). ``slots`` are the configs' positions in ``configs``."""
    groups: dict[tuple, dict] = {}
    for i, cfg in enumerate(configs):
        key = (cfg.get('target', DEFAULT_TARGET), cfg['scene'], cfg['tier'], cfg['index'])
        task = groups.setdefault(key, {'group': [], 'slots': []})
        task['group'].append(cfg)
        task['slots'].append(i)
    return list(groups.values())


def run_task(task: dict) -> list[dict]:
    """A worker's unit of work: a difficulty probe ([its result]) or one scene's rollouts (``run_rollouts`` with
    crashes recorded: one record per config)."""
    if task.get('probe'):
        try:
            if task['probe'] == 'any_aim':
                from sim_bridge.bench.aim_search import probe_any_aim

                return [probe_any_aim(task)]
            return [probe_lattice(task)]
        except Exception as exc:  # noqa: BLE001 — a broken probe is reported, the benchmark goes on
            return [{**task, 'failure': f'crash: {type(exc).__name__}: {exc}'}]
    from sim_bridge.inprocess import run_rollouts

    return run_rollouts(task['group'], catch=True)


# --- running ---------------------------------------------------------------------------------------------------

def _set_worker_threads(threads: int) -> None:
    """Cap each worker's native thread pools so J workers share the cores instead of oversubscribing them."""
    for var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS', 'NUMBA_NUM_THREADS'):
        os.environ[var] = str(threads)
    # one rollout per worker process, run from one thread: numba's own work queue suffices (and does not warn that
    # the installed TBB is too old)
    os.environ.setdefault('NUMBA_THREADING_LAYER', 'workqueue')


def _worker_main(conn, threads: int) -> None:
    """Worker process: receive (index, config) over its pipe, answer (index, record); None ends it. A Ctrl-C at the
    terminal reaches the whole process group: the parent decides, so the worker ignores SIGINT."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _set_worker_threads(threads)

    while True:
        msg = conn.recv()
        if msg is None:
            break
        index, cfg = msg
        conn.send((index, run_task(cfg)))
    conn.close()


class _Progress:
    """Progress on stderr: a one-line bar redrawn on a terminal, else (a log file) one line a minute."""

    def __init__(self, total: int, label: str = 'avplug-bench rollouts', missed: str = 'not extracted') -> None:
        self.total, self.done, self.failed = total, 0, 0
        self.label, self.missed = label, missed  # missed: a rollout that did not extract, or a probe found unsolvable
        self.tty = sys.stderr.isatty()
        self.t0 = time.monotonic()
        self._next_log = self.t0 + 60.0

    def update(self, results: list[dict]) -> None:
        self.done += len(results)
        self.failed += sum((r.get('solvable') is False) if r.get('probe') else not r.get('success') for r in results)
        elapsed = time.monotonic() - self.t0
        eta = elapsed / self.done * (self.total - self.done)
        if self.tty:
            width = 30
            filled = int(width * self.done / max(1, self.total))
            sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} "
                             f"{self.missed} {self.failed}  {elapsed:5.0f}s elapsed, ~{eta:4.0f}s left ")
            sys.stderr.flush()
        elif time.monotonic() >= self._next_log or self.done == self.total:
            self._next_log = time.monotonic() + 60.0
            print(f'{self.label}: {self.done}/{self.total} done ({self.failed} {self.missed}), '
                  f'{elapsed:.0f} s elapsed, ~{eta:.0f} s left', file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.tty:
            sys.stderr.write('\n')
            sys.stderr.flush()


def _crash_records(task: dict, reason: str) -> list[dict]:
    """The results of a task whose worker died: every config of it failed with ``reason``."""
    if task.get('probe'):
        return [{**task, 'failure': reason}]
    from sim_bridge.inprocess import failure_record

    return [failure_record(cfg, reason) for cfg in task['group']]


def run_local(configs: list[dict], jobs: int, progress: _Progress, records: list) -> list[dict]:
    """Run every task (``configs``); ``jobs`` spawned workers (0: in this process). ``records`` (one slot per task,
    None) is filled with each task's results as it finishes, so a stop keeps what was done."""
    if jobs == 0:
        for i, cfg in enumerate(configs):
            records[i] = run_task(cfg)
            progress.update(records[i])
        return records  # type: ignore[return-value]

    import multiprocessing as mp
    from multiprocessing.connection import wait

    ctx = mp.get_context('spawn')  # no fork: pybullet / open3d / numba state must not be inherited
    threads = max(1, (os.cpu_count() or 1) // jobs)
    pending = deque(range(len(configs)))
    workers: list[dict] = []  # {'proc', 'conn', 'task'}

    def start_worker() -> dict:
        parent, child = ctx.Pipe(duplex=True)
        proc = ctx.Process(target=_worker_main, args=(child, threads), daemon=True)
        proc.start()
        child.close()
        return {'proc': proc, 'conn': parent, 'task': None}

    def dispatch(w: dict) -> None:
        if pending:
            w['task'] = pending.popleft()
            w['conn'].send((w['task'], configs[w['task']]))
        else:
            w['task'] = None
            try:
                w['conn'].send(None)
            except (BrokenPipeError, OSError):
                pass

    for _ in range(min(jobs, len(configs))):
        w = start_worker()
        workers.append(w)
        dispatch(w)
    try:
        while any(w['task'] is not None for w in workers):
            busy = [w for w in workers if w['task'] is not None]
            ready = wait([w['conn'] for w in busy] + [w['proc'].sentinel for w in busy], timeout=5.0)
            for w in busy:
                if w['conn'] not in ready and w['proc'].sentinel not in ready:
                    continue
                index = w['task']
                try:
                    got, record = w['conn'].recv() if w['conn'].poll() else (None, None)
                except (EOFError, OSError):
                    got, record = None, None
                if got == index:
                    records[index] = record
                    progress.update(record)
                    dispatch(w)
                    continue
                # no answer and the process is gone: it died mid-rollout; record it and replace the worker
                w['proc'].join(timeout=10.0)
                if w['proc'].is_alive():
                    continue  # spurious wake-up; the answer is still coming
                records[index] = _crash_records(
                    configs[index], f"crash: worker process died (exit code {w['proc'].exitcode})")
                progress.update(records[index])
                w['conn'].close()
                fresh = start_worker()
                w.update(fresh)
                dispatch(w)
    finally:
        for w in workers:
            if shutdown.requested():  # stopping: a rollout in progress is not waited for
                w['proc'].terminate()  # our own child, by its handle
            w['proc'].join(timeout=10.0)
            if w['proc'].is_alive():
                w['proc'].terminate()
    return records  # type: ignore[return-value]


def run_ray(configs: list[dict], address: Optional[str], progress: _Progress, records: list) -> list[dict]:
    """Run every task as a Ray task of the same function (``run_task``); a task that crashes is recorded, not lost.
    ``records`` is filled as tasks finish (see ``run_local``)."""
    import ray  # optional extra, imported only here

    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    try:
        task = ray.remote(max_retries=0)(run_task)
        refs = {task.remote(cfg): i for i, cfg in enumerate(configs)}
        remaining = list(refs)
        while remaining:
            ready, remaining = ray.wait(remaining, num_returns=1)
            for ref in ready:
                i = refs[ref]
                try:
                    records[i] = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 — a dead Ray worker surfaces here as a RayError
                    records[i] = _crash_records(configs[i],
                                                f'crash: {type(exc).__name__}: {str(exc).splitlines()[0]}')
                progress.update(records[i])
        return records  # type: ignore[return-value]
    finally:
        ray.shutdown()


def run_keeping_results(run: Callable[[], object], progress: _Progress) -> Optional[str]:
    """Run ``run()`` (``run_local`` / ``run_ray``, which fill their slots as tasks finish) so that a Ctrl-C or SIGTERM
    stops it and keeps what was done; returns the name of the signal that stopped it, or None. Call it inside
    ``shutdown.deferred()``, so that writing the results afterwards is never cut short."""
    try:
        with shutdown.unwinding():  # Ctrl-C / SIGTERM raises here
            run()
    except shutdown.ShutdownRequested as stop:
        shutdown.STATE.acknowledged = True  # first, and no call (shutdown._State): no re-raise while writing
        return signal.Signals(stop.signum).name
    finally:
        progress.close()
    return None


# --- the sub-command ---------------------------------------------------------------------------------------------

def _fail(message: str) -> int:
    print(f'avplug-bench rollouts: error: {message}', file=sys.stderr)
    return 2


def main(args: argparse.Namespace) -> int:
    if args.scene_file is not None and not Path(args.scene_file).is_file():
        return _fail(f'--scene-file {args.scene_file!r} is not a readable file')
    if args.scene_file is not None and args.target is not None:
        return _fail('--target picks the built-in tiers\' target; a scene file names its own (an entry with '
                     '"target: true", or a top-level "target:"): leave --target out')
    if args.scene_file is not None:
        from sim_bridge.scene_file import SceneFileError, load_scene_file

        try:  # the file's target kind labels its records (and a bad file fails here, once, not in every worker)
            args.scene_file_target = next(r.kind for r in load_scene_file(args.scene_file)[1] if r.is_target)
        except SceneFileError as exc:
            return _fail(str(exc))
    if args.address is not None and args.backend != 'ray':
        return _fail('--address needs --backend ray')
    realistic = args.sensing == 'realistic'
    if realistic and args.oracle == 'dexnet3':
        return _fail('--sensing realistic decides graspability with the planarity planner on the perceived frames: '
                     'it cannot take --oracle dexnet3')
    if realistic and args.detector == 'ground_truth':
        return _fail('--sensing realistic detects the target with the HSV detector: it cannot take --detector '
                     'ground_truth')
    args.oracle = args.oracle or ('planarity' if realistic else 'dexnet3')
    args.detector = args.detector or ('hsv' if realistic else 'ground_truth')
    if args.backend == 'ray':
        try:
            import ray  # noqa: F401
        except ImportError:
            return _fail("--backend ray needs the optional 'ray' package (pip install ray); it is not installed")
    try:
        configs = build_configs(args)
    except ValueError as exc:
        return _fail(str(exc))
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return _fail(f'cannot create --out {str(out)!r}: {exc.strerror}')

    t0 = time.monotonic()
    load_before = os.getloadavg()[0]
    groups = group_tasks(configs)
    tasks = groups + build_probes(args)
    progress = _Progress(len(configs) + len(tasks) - len(groups))
    slots: list[Optional[list]] = [None] * len(tasks)
    with shutdown.deferred():  # writing the results is never cut short
        interrupted = run_keeping_results(
            (lambda: run_ray(tasks, args.address, progress, slots)) if args.backend == 'ray'
            else (lambda: run_local(tasks, args.jobs, progress, slots)), progress)
        by_config: list[Optional[dict]] = [None] * len(configs)  # records back in config (table) order
        for task, results in zip(groups, slots):
            for slot, record in zip(task['slots'], results or []):
                by_config[slot] = record
        probes = [r for results in slots[len(groups):] if results for r in results]
        return _write_outputs(args, configs, [r for r in by_config if r is not None], probes, t0, load_before,
                              interrupted)


def _write_outputs(args, configs: list[dict], records: list[dict], probes: list[dict], t0: float,
                   load_before: float, interrupted: Optional[str]) -> int:
    from sim_bridge.bench.report_table import difficulty, format_difficulty, format_table, plot_boxes, summarize

    out = Path(args.out)
    wall_s = time.monotonic() - t0
    rows = summarize(records, args.max_steps)
    hardness = difficulty(records, probes)
    summary = {
        'configs': rows, 'difficulty': hardness, 'oracle': args.oracle, 'targets': list(targets_of(args)),
        'rollouts_per_config': args.rollouts, 'seed': args.seed, 'jobs': args.jobs,
        'backend': args.backend, 'scene_file': args.scene_file, 'max_steps': args.max_steps,
        'detector': args.detector, 'sensing': args.sensing, 'arm': args.arm,
        'planner_params': parse_planner_params(args.planner_param),
        'episode_params': parse_episode_params(args.episode_param),
        'grasp_params': parse_grasp_params(args.grasp_param),
        'wall_s': round(wall_s, 2), 'cpu_count': os.cpu_count(),
        'load_avg_1min': [round(load_before, 2), round(os.getloadavg()[0], 2)],
        'interrupted': interrupted, 'rollouts_planned': len(configs),
    }
    shutdown.write_text_atomic(out / 'results.json', json.dumps({'rollouts': records, 'probes': probes,
                                                                'summary': summary}, indent=1) + '\n')
    table = format_table(rows) + '\n' + format_difficulty(hardness)
    header = (f'Rollouts: {args.rollouts} per configuration, seed {args.seed}, target '
              f"{', '.join(targets_of(args))}, oracle {args.oracle}, sensing "
              f'{args.sensing}, detector {args.detector}, arm {args.arm}, {args.jobs} jobs '
              f'({args.backend}), {wall_s:.0f} s wall, load {load_before:.1f} -> {os.getloadavg()[0]:.1f} on '
              f'{os.cpu_count()} CPUs.'
              + (' Planner params: ' + ', '.join(f'{k}={v}' for k, v in summary['planner_params'].items()) + '.'
                 if summary['planner_params'] else '')
              + (' Episode params: ' + ', '.join(f'{k}={v}' for k, v in summary['episode_params'].items()) + '.'
                 if summary['episode_params'] else '')
              + (' Grasp params: ' + ', '.join(f'{k}={v}' for k, v in summary['grasp_params'].items()) + '.'
                 if summary['grasp_params'] else '')
              + (f' Interrupted by {interrupted} after {len(records)} of {len(configs)} rollouts.' if interrupted
                 else '') + '\n\n')
    shutdown.write_text_atomic(out / 'table.md', header + table)
    plot_boxes(records, 'steps', out / 'steps.png')
    plot_boxes(records, 'distance_m', out / 'distance.png')
    print(table)

    def pooled(policy: str, key: str) -> Optional[float]:
        vals = [r[key] for r in records if r['policy'] == policy and r.get('grasp_found')]
        return float(np.median(vals)) if vals else None

    plan = [t for r in records if r['policy'] == 'avplug' for t in (r.get('plan_ms') or [])]
    plan_1cm = [t for r in records if r['policy'] == 'avplug' and r.get('resolution_m') is not None
                and abs(float(r['resolution_m']) - 0.01) < 1e-9 for t in (r.get('plan_ms') or [])]
    print(json.dumps({
        'results': str(out / 'results.json'), 'table': str(out / 'table.md'),
        'configs': len(rows), 'rollouts': len(records), 'wall_s': round(wall_s, 1),
        'success_rate': {p: (sum(bool(r['success']) for r in records if r['policy'] == p)
                             / max(1, sum(r['policy'] == p for r in records)))
                         for p in sorted({r['policy'] for r in records})},
        'grasp_found_rate': {p: (sum(bool(r['grasp_found']) for r in records if r['policy'] == p)
                                 / max(1, sum(r['policy'] == p for r in records)))
                             for p in sorted({r['policy'] for r in records})},
        'steps_median': {p: pooled(p, 'steps') for p in sorted({r['policy'] for r in records})},
        'distance_median_m': {p: pooled(p, 'distance_m') for p in sorted({r['policy'] for r in records})},
        'avplug_plan_ms_median': float(np.median(plan)) if plan else None,
        'avplug_plan_ms_median_1cm': float(np.median(plan_1cm)) if plan_1cm else None,
        'avplug_plan_calls_1cm': len(plan_1cm),
    }))
    return 0
