"""The worker pool of ``analyze`` ends cleanly, whenever it is shut down.

``process_pool`` starts its workers from a thread (a head start while the drum is located).
A pool shut down before that thread submits (a short run, an error at once) made the thread
raise ``RuntimeError: cannot schedule new futures after shutdown``: an unhandled exception on a
thread, reported by pytest as ``PytestUnhandledThreadExceptionWarning`` at the end of runs that
went well.
"""

from __future__ import annotations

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
