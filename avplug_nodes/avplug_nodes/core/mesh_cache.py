"""Per-mesh caches of derived geometry (stable poses, footprints, surface samples, registration models, oracle
grasps): one content digest of a mesh, and one small bounded cache type, so building many scenes and planners in one
process recomputes nothing a mesh already gave; and the on-disk side (``cache_folder``, ``write_npz_atomic``) for
what is worth keeping between processes (the oracle's precomputed grasps, the stable poses).

A cached value is shared by every caller: treat it as read-only (arrays are returned with ``writeable=False`` where
the cache owner can do so).

On disk: ``$AVPLUG_CACHE_DIR`` (default ``~/.cache/avplug``), one folder per kind, one ``.npz`` per key, written
through a temporary file and ``os.replace`` (a reader never sees half a file); a file that does not load or check
out is recomputed and rewritten by its owner, never trusted.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from collections import OrderedDict
from pathlib import Path
from typing import Callable, Generic, Hashable, Mapping, TypeVar

import numpy as np
import trimesh

V = TypeVar('V')

CACHE_ENV_VAR = 'AVPLUG_CACHE_DIR'
DEFAULT_CACHE_ROOT = Path('~/.cache/avplug')


def cache_folder(kind: str) -> Path:
    """The on-disk folder of one kind of cached data: ``$AVPLUG_CACHE_DIR/<kind>`` (default ``~/.cache/avplug``; read
    at every call, so a test or a user can point it elsewhere)."""
    env = os.environ.get(CACHE_ENV_VAR)
    return (Path(env) if env else DEFAULT_CACHE_ROOT).expanduser() / kind


def write_npz_atomic(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """Write ``arrays`` to ``path`` as compressed .npz through a temporary file in the same folder and
    ``os.replace``; the temporary file is removed if anything (a stop included) interrupts the write."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + '.', suffix='.tmp', dir=str(path.parent))
    try:
        with os.fdopen(fd, 'wb') as fh:
            np.savez_compressed(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def mesh_digest(mesh: trimesh.Trimesh) -> str:
    """Hex digest of a mesh's geometry: its vertices (float64) and faces (int64), shapes included."""
    verts = np.ascontiguousarray(np.asarray(mesh.vertices, dtype=np.float64))
    faces = np.ascontiguousarray(np.asarray(mesh.faces, dtype=np.int64))
    h = hashlib.blake2b(digest_size=16)
    h.update(repr((verts.shape, faces.shape)).encode())
    h.update(verts.tobytes())
    h.update(faces.tobytes())
    return h.hexdigest()


class BoundedCache(Generic[V]):
    """A least-recently-used dict of at most ``max_entries`` values, filled by ``get(key, compute)``."""

    def __init__(self, max_entries: int = 16) -> None:
        if max_entries < 1:
            raise ValueError(f'max_entries must be >= 1, got {max_entries}')
        self.max_entries = int(max_entries)
        self._items: OrderedDict[Hashable, V] = OrderedDict()

    def get(self, key: Hashable, compute: Callable[[], V]) -> V:
        """The value cached under ``key``, computing (and caching) ``compute()`` when there is none."""
        if key in self._items:
            self._items.move_to_end(key)
            return self._items[key]
        value = compute()
        self._items[key] = value
        while len(self._items) > self.max_entries:
            self._items.popitem(last=False)
        return value

    def __len__(self) -> int:
        return len(self._items)

    def clear(self) -> None:
        self._items.clear()
