"""The worker pool of ``analyze`` and the chunked pass it runs.

:func:`process_pool` / :func:`worker_pool` -- processes forked from a fork server that has
imported :data:`WORKER_MODULES` once (never from a process that has decoded video: OpenCV's
locks); :func:`_run_pass` -- one decoder thread fills the shared frame ring
(:mod:`drumpiv.camera.frame_ring`) while the workers measure chunks of
:data:`CHUNK_PAIRS` pairs, whose results are collected in chunk order.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from drumpiv.pipeline._pairs import _chunk_frames, _run_chunk

log = logging.getLogger(__name__)


def release_freed_memory() -> None:
    """Give the memory freed so far back to the system (glibc's ``malloc_trim``; a no-op
    elsewhere).

    The decoder threads and the rim search free hundreds of MB of large temporaries at 1080p,
    which glibc keeps in its per-thread arenas: the process would carry them through the whole
    pass as resident memory it does not use.
    """
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.malloc_trim(0)
    except (OSError, AttributeError):
        pass


#: Modules a worker needs, imported once by the fork server that the workers fork from. The
#: figures' (matplotlib) among them: imported there once, their pages are shared by the workers
#: (measured: peak RSS of the largest process 364 -> 327 MB at 720p, PSS of all 767 -> 650 MB,
#: figures 0.6 -> 0.25 s), where each worker importing it for its figure paid it again.
#: Not OpenPIV's ``openpiv.pyprocess`` (:data:`FFT_MODULES`): the default pass never uses it.
#: ``scipy.ndimage``: the PIV's fill of unknown nodes imports it (in a function, for the
#: processes that never run the PIV) in the first chunk of every pass; imported here once,
#: not by each worker (measured: 0.11 s of CPU and 21 modules per worker).
WORKER_MODULES = ["drumpiv.pipeline._pairs", "drumpiv.pipeline._ensemble",
                  "drumpiv.pipeline.figure_plan", "drumpiv.piv.strip",
                  "drumpiv.surface.detect", "drumpiv.surface._kernels", "drumpiv.piv._kernels",
                  "drumpiv.piv.profile", "scipy.ndimage",
                  "drumpiv.piv.ensemble", "drumpiv.pipeline._preload", "drumpiv.figures.analysis"]
#: What a pass that correlates with OpenPIV's circular FFT imports besides
#: (:func:`drumpiv.piv.strip.uses_circular_fft`: an unbinned first pass, small grains or
#: ``correlation="fft"``; the whole-bed field): ``openpiv.pyprocess`` and with it
#: scipy.signal and scipy.stats, the largest import of the fork server. Whether a video needs
#: it is known once its drum is found, after the pool has started: :func:`import_on_workers`.
FFT_MODULES = ["openpiv.pyprocess"]


def refuse_inside_worker() -> None:
    """Raise :class:`~drumpiv.errors.UsageError` when called while a worker process (or the
    fork server) imports the user's script.

    Every worker imports the main script as ``__mp_main__``; a script that calls drumpiv at
    its top level then starts a second run there, which finds the first one's lock on its
    ``--out`` ("being written by another drumpiv run") and breaks the pool
    (``BrokenProcessPool``): two messages that point away from the cause.
    """
    import multiprocessing
    import sys

    # ``_inheriting``: multiprocessing's own flag while a child imports the main script (its
    # spawn start method refuses new processes then, with the same advice)
    if (getattr(multiprocessing.current_process(), "_inheriting", False)
            or getattr(sys.modules.get("__main__"), "__name__", "") == "__mp_main__"):
        from drumpiv.errors import UsageError

        raise UsageError(
            "drumpiv was started again inside one of its own worker processes: your script "
            "calls it at its top level, and every worker imports the script. Put the call "
            "under `if __name__ == \"__main__\":`, as for any use of multiprocessing")


def process_pool(max_workers: int, modules=()) -> ProcessPoolExecutor:
    """A process pool whose workers fork from a clean fork server, started at once.

    Forking a process that has already decoded video with OpenCV deadlocks the child at its
    first OpenCV call (the parent's thread-pool locks are copied held), so the workers are not
    forked from this process. They fork from multiprocessing's fork server, a fresh interpreter
    that has imported :data:`WORKER_MODULES` once and never decoded anything: the import is
    paid once per session, not once per worker, and forking a worker then takes milliseconds.
    Every worker is started here (:func:`_warm`), so that it starts while this process finds
    the drum, not when the first chunk waits for it. ``modules``: imported there too (e.g.
    :data:`FFT_MODULES`), where already known to be needed; the fork server is the
    interpreter's one, so its imports are those of the first pool that started it.
    """
    import multiprocessing

    refuse_inside_worker()
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(WORKER_MODULES + [m for m in modules if m not in WORKER_MODULES])
    ex = ProcessPoolExecutor(max_workers=max_workers, mp_context=ctx)
    # One spawn per submit without an idle worker: start them all. A start waits for the fork
    # server to finish its imports, so it is done on a thread while this process goes on.
    threading.Thread(target=_start_workers, args=(ex, max_workers),
                     name="drumpiv-pool-start", daemon=True).start()
    return ex


def _start_workers(ex: ProcessPoolExecutor, n: int) -> None:
    """Submit ``n`` :func:`_warm` tasks, so that the pool starts its workers now (on a thread).

    The pool may be shut down before or while this runs: a short run, an error in locating the
    drum, the end of the interpreter. Its ``submit`` then raises ``RuntimeError`` ("cannot
    schedule new futures after shutdown"), which on this thread would be an unhandled
    exception at the end of a run that went well. The warm-up is only a head start: a pool that
    is shut down needs none, and a pool that is broken says so to the tasks that need it.
    """
    for _ in range(n):
        try:
            ex.submit(_warm, WARM_HOLD_S)
        except RuntimeError:  # shut down (by its owner, or the interpreter): nothing to start
            return
        except Exception as exc:  # broken (a worker died): the real tasks will report it
            log.debug("pool warm-up stopped: %s", exc)
            return


@contextlib.contextmanager
def worker_pool(jobs: int):
    """:func:`process_pool` of ``jobs`` workers (0: one per core) for a ``with`` block, or None
    for one job; shut down at the end of the block."""
    n = _n_jobs(jobs)
    ex = process_pool(n) if n > 1 else None
    try:
        yield ex
    finally:
        if ex is not None:
            ex.shutdown(cancel_futures=True)


#: How long a warm-up task keeps its worker busy. The pool spawns a worker on a submit only
#: when none is idle: a warm-up that returned before the next submit left that worker idle,
#: and on a loaded machine (the test suite beside two records) a pool of 2 started 1. The
#: first real chunk comes after the drum is found (~1 s later), so this delays nothing.
WARM_HOLD_S = 0.25


def _warm(hold_s: float = 0.0) -> int:
    """A task whose only purpose is to make the pool start a worker: it keeps the worker busy
    for ``hold_s`` so that the next warm-up finds none idle (:data:`WARM_HOLD_S`)."""
    if hold_s > 0:
        time.sleep(hold_s)
    return os.getpid()


def _import_modules(names) -> int:
    """A task: import ``names`` in this worker (see :func:`import_on_workers`)."""
    import importlib

    for name in names:
        importlib.import_module(name)
    return os.getpid()


def import_on_workers(executor, names, n: int) -> list:
    """Submit ``n`` tasks that import ``names`` (their futures): the modules a video turned out
    to need beyond the fork server's, imported by the workers while this process goes on,
    instead of in the middle of their first chunk. Submitted after the tasks already queued,
    they run as the workers free up; a worker that gets none imports the modules when it
    first uses them, with the same results; a module a worker has already costs it nothing.
    Nothing is submitted without an executor."""
    if executor is None or not names:
        return []
    return [executor.submit(_import_modules, tuple(names)) for _ in range(max(int(n), 1))]


#: Frame pairs per chunk of the pass, at most (fixed: serial and parallel runs measure the same
#: chunks); fewer for large frames, so that the frames in flight stay within RING_MB.
CHUNK_PAIRS = 24
#: Memory the frames of the chunks in flight may take (the ring), MB, for two workers.
RING_MB = 64.0


def chunk_pairs(source, pair_stride: int = 1) -> int:
    """Pairs per chunk for this video: :data:`CHUNK_PAIRS`, fewer where the frames are large.

    Two workers keep four chunks in flight and the decoder fills a fifth; those five chunks'
    frames must fit in :data:`RING_MB`. It depends on the frame size only, never on the number
    of workers (the serial and parallel results must be the same chunks).
    """
    per_chunk = RING_MB * 2**20 / (6 * ring_bytes(source) * max(int(pair_stride), 1))
    return int(max(4, min(CHUNK_PAIRS, per_chunk)))


#: Fields of a chunk task that are the same object in every chunk of a pass and may be large
#: (the damage check's still reference, 1.07 MB pickled at 720p; the glare mask, a full frame;
#: the still background of the motion detector; the ensemble's predictor): sent to the workers
#: once per pass through the frame ring (:func:`_shared_fields`), not with every chunk.
SHARED_TASK_FIELDS = ("still_ref", "auto_excluded", "background", "ensemble", "static_light")


def _shared_fields(tasks) -> dict:
    """The :data:`SHARED_TASK_FIELDS` that every task holds as the same object (not None)."""
    out = {}
    for name in SHARED_TASK_FIELDS:
        first = getattr(tasks[0], name, None)
        if first is not None and all(getattr(t, name, None) is first for t in tasks):
            out[name] = first
    return out


def _run_with_shared(runner, task, ref):
    """A task for a worker: ``runner(task, ref)`` with the pass's shared fields put back."""
    from dataclasses import replace

    fields = ref.shared()
    return runner(replace(task, **fields) if fields else task, ref)


def _run_pass(tasks, source, start, stop, jobs, executor, parallel, collect,
              runner=None) -> dict:
    """Run the chunks over frames decoded once into a :class:`~drumpiv.camera.frame_ring.FrameRing`.

    Chunks go to the workers in order, at most ``2 * jobs`` at a time, and their results are
    collected in the same order; a chunk's frames stay in the ring until its result is back.
    Serially (``parallel`` False) the chunks run here, while the decoder thread reads ahead.
    Returns the pass's timings (decode, waits).
    """
    from collections import deque
    from dataclasses import replace

    from drumpiv.camera.frame_ring import FrameRing

    runner = runner or _run_chunk
    spans = [_chunk_frames(t) for t in tasks]
    max_inflight = 2 * jobs if parallel else 1
    longest = max(hi - lo + 1 for lo, hi in spans)
    n_slots = (max_inflight + 1) * longest + 2
    own = parallel and executor is None
    ex = (executor or process_pool(jobs)) if parallel else None
    wait_s = 0.0
    pending: deque = deque()

    def _finish():
        nonlocal wait_s
        i, item = pending.popleft()
        t0 = time.perf_counter()
        res = item.result() if parallel else item
        wait_s += time.perf_counter() - t0
        collect(res)
        later = [spans[j][0] for j, _ in pending] + ([spans[i + 1][0]] if i + 1 < len(tasks)
                                                      else [stop])
        ring.release(min(later))

    shared = _shared_fields(tasks) if parallel and tasks else {}
    blank = dict.fromkeys(shared)
    ring = FrameRing(source, start, stop, n_slots, shared=parallel, shared_values=shared)
    try:
        for i, t in enumerate(tasks):
            lo, hi = spans[i]
            t0 = time.perf_counter()
            complete = ring.wait_for(hi)
            wait_s += time.perf_counter() - t0
            if not complete:  # a truncated file (allowed): this chunk runs on what decoded
                hi = ring.n_decoded - 1
                if hi < t.first_pair + t.pair_gap:
                    break
                t = replace(t, last_frame=hi, stop_pair=min(t.stop_pair, hi - t.pair_gap + 1),
                            report_stop=min(t.report_stop, hi + 1))
                spans[i] = (lo, hi)
            if parallel:
                sent = replace(t, **blank) if blank else t
                pending.append((i, ex.submit(_run_with_shared, runner, sent, ring.ref())))
            else:
                pending.append((i, runner(t, ring)))
            while len(pending) > (max_inflight - 1 if parallel else 0):
                _finish()
            if not complete:
                break
        while pending:
            _finish()
    finally:
        decode_s, decode_wait_s = ring.decode_s, ring.wait_s
        ring.close()
        if own:
            ex.shutdown(cancel_futures=True)
    return {"decode_s": decode_s, "decoder_waited_s": decode_wait_s, "collect_wait_s": wait_s,
            "n_slots": n_slots, "ring_mb": n_slots * ring_bytes(source) / 2**20}


def ring_bytes(source) -> int:
    """Bytes of one frame slot."""
    return int(np.prod(source.shape)) * np.dtype(source.dtype).itemsize


def _n_jobs(jobs: int) -> int:
    return max(1, os.cpu_count() or 1) if jobs <= 0 else jobs
