"""The worker pool of ``analyze`` ends cleanly, whenever it is shut down.

``process_pool`` starts its workers from a thread (a head start while the drum is located).
A pool shut down before that thread submits (a short run, an error at once) made the thread
raise ``RuntimeError: cannot schedule new futures after shutdown``: an unhandled exception on a
thread, reported by pytest as ``PytestUnhandledThreadExceptionWarning`` at the end of runs that
went well.
"""

from __future__ import annotations

import platform
import subprocess
import sys
import threading
import types

import pytest

from drumpiv.pipeline import pool


@pytest.mark.filterwarnings("error::pytest.PytestUnhandledThreadExceptionWarning")
def test_a_pool_shut_down_before_its_workers_start_raises_on_no_thread(monkeypatch):
    held = []

    class Held(threading.Thread):
        """A thread that waits for the test to start it (the worst order, every time)."""

        def start(self):
            held.append(self)

    monkeypatch.setattr(pool, "threading", types.SimpleNamespace(Thread=Held))
    raised = []
    monkeypatch.setattr(threading, "excepthook", raised.append)
    ex = pool.process_pool(2)
    ex.shutdown(cancel_futures=True)  # before the warm-up thread has run
    assert [t.name for t in held] == ["drumpiv-pool-start"]
    for t in held:
        threading.Thread.start(t)
        t.join(timeout=60)
        assert not t.is_alive()
    assert not raised, [f"{a.exc_type.__name__}: {a.exc_value}" for a in raised]


def test_the_warm_up_still_starts_the_workers():
    """The fix must not stop the head start: a live pool gets its workers from the thread."""
    ex = pool.process_pool(2)
    try:
        for t in [t for t in threading.enumerate() if t.name == "drumpiv-pool-start"]:
            t.join(timeout=120)
        assert len(ex._processes) == 2  # both started, before any real task
        assert ex.submit(pool._warm).result(timeout=60) in {p.pid for p in
                                                            ex._processes.values()}
    finally:
        ex.shutdown(cancel_futures=True)


_FAULTS = """
import resource
import numpy as np
from drumpiv.piv import _correlation

# the last pass's correlation of a 720p strip: 30 windows of 24 x 96 px, shifts up to 4 px
rng = np.random.default_rng(0)
img_a, img_b = rng.random((2, 292, 225), dtype=np.float32) * 200
tops, lefts = (np.arange(30) % 20) * 12, (np.arange(30) % 2) * 96 + 10
kw = dict(tops=tops, lefts=lefts, integrals_a=_correlation.integral_images(img_a),
          integrals_b=_correlation.integral_images(img_b), max_shift=(4, 4))
wa, wb = (np.stack([x[t:t + 24, l:l + 96] for t, l in zip(tops, lefts)]) for x in (img_a, img_b))
for _ in range(3):
    _correlation.full_ncc(wa, wb, **kw)
r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    _correlation.full_ncc(wa, wb, **kw)
faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0) / 20
"""


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's malloc parameters")
def test_the_workers_keep_their_freed_heap_between_pairs():
    """A worker does not fault the same pages in again on every pair.

    The fork server imports ``_preload``, which sets glibc's trim and mmap thresholds
    (``keep_freed_heap``), and its workers inherit them. Under the default ones, the
    correlation's few MB of buffers, freed at the end of a pair, are given back to the system
    and faulted in again on the next: ~500 minor page faults per call of this correlation
    alone, and ~700 a pair on the 720p strip of the benchmark's drum, a large part of its CPU.
    (Whether the default faults depends on all that a pair allocates: pipelines of other
    sizes may not; this call alone does.)"""
    # in a worker of the pool (eval and a string: nothing of this test module to unpickle)
    ex = pool.process_pool(1)
    try:
        kept = ex.submit(eval, f"(lambda g: (exec({_FAULTS!r}, g), g['faults'])[1])({{}})"
                         ).result(timeout=300)
    finally:
        ex.shutdown(cancel_futures=True)
    # and in a plain interpreter, with glibc's defaults
    out = subprocess.run([sys.executable, "-c", _FAULTS + "print(faults)"], capture_output=True,
                         text=True, timeout=300, check=True)
    default = float(out.stdout.split()[-1])
    assert kept < 5, (kept, default)
    assert default > 100, (kept, default)  # what the setting is for


_WORKER_MODULES = """
import json
import probe_loaded
from drumpiv.pipeline import pool

names = ["openpiv.pyprocess", "scipy.signal", "scipy.stats", "pandas", "xarray", "dask",
         "drumpiv.piv.strip", "drumpiv.figures.analysis", "numba"]
ex = pool.process_pool(2)
try:
    before = ex.submit(probe_loaded.loaded, names).result(timeout=300)
    done = [f.result(timeout=300) for f in pool.import_on_workers(ex, pool.FFT_MODULES, 2)]
    after = ex.submit(probe_loaded.loaded, names).result(timeout=300)
finally:
    ex.shutdown()
print(json.dumps([before, after, done]))
"""


def test_the_workers_import_only_what_the_default_pass_uses(tmp_path):
    """The fork server imports the pass's and the figures' modules, and none of what the
    default pass never uses (OpenPIV's correlation and its scipy.signal, pandas, the output
    stage's xarray): a worker has them only once :func:`pool.import_on_workers` asks."""
    import json
    import os

    (tmp_path / "probe_loaded.py").write_text(
        "import os, sys\n\ndef loaded(names):\n"
        "    return os.getpid(), [n for n in names if n in sys.modules]\n")
    env = {**os.environ,
           "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])}
    out = subprocess.run([sys.executable, "-c", _WORKER_MODULES], capture_output=True,
                         text=True, timeout=600, env=env, check=True)
    (_, before), (pid, after), done = json.loads(out.stdout.strip().splitlines()[-1])
    assert set(before) == {"drumpiv.piv.strip", "drumpiv.figures.analysis", "numba"}
    assert len(done) == 2
    if pid in done:  # that worker ran an import task (both may have gone to one worker)
        assert {"openpiv.pyprocess", "scipy.signal"} <= set(after)
    assert not {"pandas", "xarray", "dask"} & set(after)


def test_a_script_without_a_main_guard_is_told_so(monkeypatch):
    """A worker imports the user's script; a top-level drumpiv call there would start a second
    run (its --out locked by the first, the pool broken). multiprocessing marks that import
    with ``_inheriting``: drumpiv then refuses, naming the fix."""
    import multiprocessing

    from drumpiv.errors import UsageError
    from drumpiv.pipeline.pool import refuse_inside_worker

    refuse_inside_worker()  # the main process: nothing to say
    monkeypatch.setattr(multiprocessing.current_process(), "_inheriting", True, raising=False)
    with pytest.raises(UsageError, match='__name__ == "__main__"'):
        refuse_inside_worker()
