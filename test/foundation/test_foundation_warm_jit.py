"""sim_bridge.warm_jit: the bootstrap's numba warm-up names every kernel it left cold."""
import sys
import textwrap

from sim_bridge.warm_jit import KERNEL_MODULES, uncompiled_kernels


def test_uncompiled_kernels_names_a_kernel_until_it_is_compiled(tmp_path, monkeypatch):
    (tmp_path / 'warm_jit_probe.py').write_text(textwrap.dedent('''
        import numba

        @numba.njit
        def add_one(x):
            return helper(x) + 1.0

        @numba.njit(inline='always')
        def helper(x):
            return x

        def plain(x):
            return x
    '''))
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        import warm_jit_probe

        assert uncompiled_kernels(('warm_jit_probe',)) == ['warm_jit_probe.add_one']  # not the inlined helper
        assert warm_jit_probe.add_one(1.0) == 2.0
        assert uncompiled_kernels(('warm_jit_probe',)) == []
    finally:
        sys.modules.pop('warm_jit_probe', None)


def test_the_warm_up_covers_the_modules_that_hold_kernels():
    """Every project module with a numba kernel is one the warm-up checks."""
    import pathlib
    import re

    root = pathlib.Path(__file__).resolve().parents[2]
    with_kernels = set()
    for pkg in ('avplug_msgs_py', 'avplug_nodes', 'sim_bridge'):
        for path in (root / pkg / pkg).rglob('*.py'):
            if re.search(r'^\s*@numba\.njit', path.read_text(), re.MULTILINE):
                with_kernels.add('.'.join(path.relative_to(root / pkg).with_suffix('').parts))
    assert with_kernels == set(KERNEL_MODULES)


def test_a_kernel_compiled_only_inside_a_cached_caller_is_not_cold(tmp_path):
    """On a warm cache a callee has no signature in the process (its caller came from the cache whole), yet the
    cache holds it: a second bootstrap must not call it cold (it did, after a setup-file change, 2026-12-25)."""
    import os
    import subprocess

    (tmp_path / 'warm_jit_cached_probe.py').write_text(textwrap.dedent('''
        import numba

        @numba.njit(cache=True)
        def callee(x):
            return x * 2.0

        @numba.njit(cache=True)
        def caller(x):
            return callee(x) + 1.0
    '''))
    script = textwrap.dedent('''
        import json
        import warm_jit_cached_probe as probe
        from sim_bridge.warm_jit import uncompiled_kernels

        assert probe.caller(1.0) == 3.0
        print(json.dumps({'callee_signatures': len(probe.callee.signatures),
                          'cold': uncompiled_kernels(('warm_jit_cached_probe',))}))
    ''')
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / 'cache'),
               PYTHONPATH=os.pathsep.join([str(tmp_path), os.environ.get('PYTHONPATH', '')]))

    def run() -> dict:
        import json

        proc = subprocess.run([sys.executable, '-c', script], env=env, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr[-2000:]
        return json.loads(proc.stdout.strip().splitlines()[-1])

    assert run() == {'callee_signatures': 1, 'cold': []}  # cold cache: both compile in the process
    assert run() == {'callee_signatures': 0, 'cold': []}  # warm cache: the callee only in the cache, and not cold
