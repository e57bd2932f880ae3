"""The pixels a run excludes: the user's ``--mask`` (read once per file) and their union with
the automatic glare mask.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np


def _read_excluded(mask_path, shape):
    if not mask_path:
        return None
    p = Path(mask_path)
    return _read_mask_cached(str(p.resolve()), p.stat().st_mtime_ns, tuple(shape)[:2])


@functools.lru_cache(maxsize=4)
def _read_mask_cached(path: str, mtime_ns: int, shape: tuple):
    """A worker reads the --mask PNG once per pass, not once per chunk (keyed on its mtime, so
    an edited file is read again)."""
    from drumpiv.camera.mask import read_mask

    m = read_mask(path, shape)
    m.flags.writeable = False
    return m


def _union_excluded(a, b):
    """The pixels excluded by either mask (each may be None)."""
    if a is None or b is None:
        return b if a is None else a
    return np.asarray(a, bool) | np.asarray(b, bool)
