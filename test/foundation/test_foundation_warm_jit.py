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
