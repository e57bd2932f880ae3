"""Imported once by the worker pool's fork server (:data:`drumpiv.pipeline.pool.WORKER_MODULES`).

It runs the free-surface detector on a small drawn drum and the PIV's validation kernels on a
small grid, so that their numba kernels are loaded from their cache (or compiled, the first time
on a machine) in the fork server, before any worker exists: every worker forks with them ready
instead of paying ~0.45 s on its first frame, in the middle of the pass. It also sets the
malloc thresholds the workers inherit (:func:`keep_freed_heap`: no page faults of the same
buffers on every pair). OpenCV runs single-threaded here (below): a fork server with OpenCV's
thread pool started would fork workers that deadlock.
"""

from __future__ import annotations

import cv2
import numpy as np

from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.surface.detect import detect_surface


def warm_surface_kernels() -> bool:
    """One surface detection on a drawn half-full drum (grey bed texture, dark empty half).

    Returns whether a surface was found (the kernels ran along the whole detector).
    """
    rng = np.random.default_rng(0)
    ny, nx, r = 240, 320, 100.0
    yy, xx = np.mgrid[0:ny, 0:nx]
    inside = (xx - 160.0) ** 2 + (yy - 120.0) ** 2 <= r**2
    bed = inside & (yy > 120 + 0.3 * (xx - 160))  # a bed tilted by ~17 degrees
    frame = np.full((ny, nx), 18, np.uint8)
    texture = rng.integers(90, 230, size=(ny // 4 + 1, nx // 4 + 1)).astype(np.uint8)
    frame[bed] = np.kron(texture, np.ones((4, 4), np.uint8))[:ny, :nx][bed]
    line = detect_surface(frame, DrumFrame((160.0, 120.0), r, 1e-3), grain_diameter_m=4e-3)
    return bool(line.ok)


#: Freed heap a worker keeps for its next allocation, and the size from which an allocation is
#: mapped on its own (glibc's ``M_TRIM_THRESHOLD`` and ``M_MMAP_THRESHOLD``;
#: :func:`keep_freed_heap`).
WORKER_HEAP_KEEP_BYTES = 8 << 20


def keep_freed_heap(nbytes: int = WORKER_HEAP_KEEP_BYTES) -> bool:
    """Let glibc's malloc keep up to ``nbytes`` of freed heap, and map on their own only the
    allocations larger than that. False where there is no ``mallopt`` (not glibc).

    A pair's PIV allocates and frees the same few MB every pair (the correlation's zero-padded
    FFT buffers and their spectra, ~0.8 MB each at 720p). Under glibc's default, adaptive,
    thresholds the freed top of the heap is given back to the system as soon as it exceeds
    twice the largest block freed, so the next pair faults the same pages in again: measured on
    a 720p strip, ~2 ms of a pair's 7 ms of CPU went to those page faults, half the cost of the
    correlation. Set in the fork server, it holds in every worker forked from it (the malloc
    parameters are process memory); the main process keeps the default, as it gives its large
    temporaries back on purpose (:func:`drumpiv.pipeline.pool.release_freed_memory`).
    """
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # pragma: no cover - not glibc
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3  # <malloc.h>
    # both set: setting either one turns glibc's adaptive thresholds off
    return bool(mallopt(m_mmap_threshold, int(nbytes))) and bool(
        mallopt(m_trim_threshold, int(nbytes)))


def warm_piv_kernels() -> bool:
    """The PIV's compiled kernels (:mod:`drumpiv.piv._kernels`: validation, replacement,
    node extrapolation, centroids, peak search, rectangle sums) once each on a small grid,
    with the argument types :mod:`drumpiv.piv.strip` gives them (one compilation each). False
    without numba."""
    from drumpiv.piv import strip

    nb = strip._load_nb()
    if nb is None:  # pragma: no cover - numba is a dependency
        return False
    rng = np.random.default_rng(0)
    u, v = rng.normal(size=(2, 4, 3))
    in_bed = np.ones((4, 3), bool)
    bad = nb.validate(u, v, np.full((4, 3), 2.0), in_bed, 8.0, 1.05, 0.1, 2.0, 1, True)
    nb.replace_localmean(np.stack([u, v]), bad | (u > 1.0), 4, 1e-3)
    yc, xc = np.arange(4.0), np.arange(3.0)
    nb.to_nodes(u, np.repeat(yc[:, None], 3, 1), np.repeat(xc[None, :], 4, 0), yc, xc, in_bed)
    mask = np.ones((8, 8), np.uint8)
    mask[:3] = 0
    tops = np.array([0, 4], np.int64)
    nb.centroids(mask, np.array([[4, 4], [16, 16]], np.int64), tops, tops, 4, 4)
    nb.peak_search(rng.random((2, 9, 9), dtype=np.float32), 4, 4, 2, 2, 1)  # float32 maps
    one = np.array([1], np.int64)
    nb.rect_sums(rng.random((6, 6)), one, one, one - 1, one + 1, one - 1, one + 1)
    return True


# OpenCV with its own thread pool in the fork server would hand the workers that pool's locks,
# held: a forked child deadlocks at its first OpenCV call. One thread: no pool is started.
cv2.setNumThreads(1)
warm_surface_kernels()
warm_piv_kernels()
keep_freed_heap()
