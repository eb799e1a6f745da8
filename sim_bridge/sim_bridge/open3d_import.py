"""``open3d`` without its Plotly / Dash web viewer: ``from sim_bridge.open3d_import import o3d``.

open3d's ``visualization`` package imports ``draw_plotly`` when open3d is imported, and that module imports dash and
plotly: ~0.6 s of every importing process's start-up (half of open3d's import, measured with ``python -X importtime``)
for a viewer this project never calls. The simulator uses open3d's ray casting (``o3d.t.geometry.RaycastingScene``)
and its tensors only, and every ``sim_bridge`` node, benchmark worker and test process pays the import. So before
the first ``import open3d`` a stand-in for ``open3d.visualization.draw_plotly`` is registered, whose three functions
raise with this module's name; where the real one was imported already (someone imported open3d first) it is left
alone.
"""
from __future__ import annotations

import sys
import types

_PLOTLY = 'open3d.visualization.draw_plotly'


def _unavailable(*_args, **_kwargs):
    raise RuntimeError(f'{_PLOTLY} is not loaded in this process (sim_bridge.open3d_import skips its dash / plotly '
                       'import); import open3d before sim_bridge to use it')


if 'open3d' not in sys.modules and _PLOTLY not in sys.modules:
    _stub = types.ModuleType(_PLOTLY)
    _stub.__doc__ = 'Stand-in registered by sim_bridge.open3d_import: the Plotly viewer is not loaded.'
    _stub.get_plotly_fig = _stub.draw_plotly = _stub.draw_plotly_server = _unavailable
    sys.modules[_PLOTLY] = _stub

import open3d as o3d  # noqa: E402  (after the stand-in, on purpose)

__all__ = ['o3d']
