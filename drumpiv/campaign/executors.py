"""Where the runs of a batch execute: one interface, local processes or a dask.distributed cluster.

``drumpiv batch`` never talks to a process pool or a cluster directly; it asks an
:class:`Executor` to run picklable tasks and collects their results as they finish. Three
executors share the interface:

* :class:`SerialExecutor` — in the calling process (``--jobs 1``; tests, debugging);
* :class:`LocalExecutor` — a pool of worker processes on this machine (``--jobs N``);
* :class:`DaskExecutor` — the workers of a ``dask.distributed`` scheduler (``--scheduler ADDRESS``),
  or of an already-made ``distributed.Client`` / ``LocalCluster``.

The interface is deliberately small (``submit``, ``as_completed``, ``map_unordered``, ``close``),
the common part of :mod:`concurrent.futures` and :mod:`distributed`, so the batch code path is
the same whatever runs it. A task that raises does not stop the others: ``map_unordered`` yields
each task's exception in place of its result.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures import as_completed as _cf_as_completed
from dataclasses import dataclass
from typing import Any

from drumpiv.errors import InputError, UsageError

__all__ = [
    "Executor",
    "SerialExecutor",
    "LocalExecutor",
    "DaskExecutor",
    "TaskOutcome",
    "make_executor",
]


@dataclass
class TaskOutcome:
    """What one task of :meth:`Executor.map_unordered` gave: its result or its exception."""

    index: int
    result: Any = None
    error: BaseException | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


class Executor:
    """Base class: run picklable ``fn(*args)`` tasks somewhere, collect them as they finish."""

    name = "executor"

    @property
    def n_workers(self) -> int:  # pragma: no cover - overridden
        return 1

    def submit(self, fn: Callable, /, *args, **kwargs):
        """Start ``fn(*args, **kwargs)``; returns a future with ``result()`` and ``exception()``."""
        raise NotImplementedError

    def as_completed(self, futures: Iterable) -> Iterator:
        """The futures, in the order they finish."""
        raise NotImplementedError

    def cancel(self, futures: Iterable) -> None:
        """Cancel the futures not started yet (best effort)."""
        for f in futures:
            f.cancel()

    def map_unordered(self, fn: Callable, items: Iterable) -> Iterator[TaskOutcome]:
        """Run ``fn(item)`` for every item; yield a :class:`TaskOutcome` per task as it finishes.

        An exception in one task is yielded (``outcome.error``), never raised, so one bad input
        cannot stop the others. On KeyboardInterrupt the tasks not started are cancelled and the
        interrupt propagates.
        """
        futures = {}
        for i, item in enumerate(items):
            futures[self.submit(fn, item)] = i
        try:
            for fut in self.as_completed(list(futures)):
                i = futures[fut]
                exc = fut.exception()
                yield TaskOutcome(i, None if exc is not None else fut.result(), exc)
        except BaseException:
            self.cancel(futures)
            raise

    def close(self) -> None:
        """Release the workers (an executor made around a given client leaves it open)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class SerialExecutor(Executor):
    """Run each task at once, in this process (results wrapped in finished futures)."""

    name = "serial"

    @property
    def n_workers(self) -> int:
        return 1

    def submit(self, fn, /, *args, **kwargs):
        fut: Future = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # noqa: BLE001 - handed back to the caller through the future
            fut.set_exception(exc)
        return fut

    def as_completed(self, futures):
        return iter(list(futures))

    def map_unordered(self, fn, items):
        # Lazily, so that a progress bar moves and Ctrl-C stops between tasks.
        for i, item in enumerate(items):
            fut = self.submit(fn, item)
            exc = fut.exception()
            yield TaskOutcome(i, None if exc is not None else fut.result(), exc)


class LocalExecutor(Executor):
    """A pool of worker processes on this machine (:class:`concurrent.futures.ProcessPoolExecutor`).

    Parameters
    ----------
    jobs : int
        Number of worker processes; 0 means one per core.

    Notes
    -----
    Workers are spawned (a fresh interpreter each, a second or two once per pool): scripts that
    use it need the ``if __name__ == "__main__":`` guard, and the tasks must be importable
    module-level functions.
    """

    name = "local"

    def __init__(self, jobs: int = 0):
        import multiprocessing

        self._n = max(1, os.cpu_count() or 1) if jobs <= 0 else int(jobs)
        # Spawned, not forked: a fork of a process that has decoded video with OpenCV can
        # deadlock at the child's first OpenCV call (see drumpiv.pipeline.pool.process_pool).
        self._pool = ProcessPoolExecutor(max_workers=self._n,
                                         mp_context=multiprocessing.get_context("spawn"))

    @property
    def n_workers(self) -> int:
        return self._n

    def submit(self, fn, /, *args, **kwargs):
        return self._pool.submit(fn, *args, **kwargs)

    def as_completed(self, futures):
        return _cf_as_completed(list(futures))

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class DaskExecutor(Executor):
    """The workers of a dask.distributed cluster.

    Parameters
    ----------
    address_or_client : str or distributed.Client or distributed.LocalCluster
        A scheduler address (``tcp://host:8786``), a client, or a cluster to connect to.
        An executor made from an address owns its client and closes it; one made from a
        client or a cluster leaves them open.

    Notes
    -----
    Tasks run with ``pure=False`` (every submission runs, even with equal arguments: the cache of
    ``drumpiv batch`` decides what is re-run, not dask) and the workers must see the videos at
    the same paths as this machine (a shared file system).
    """

    name = "dask"

    def __init__(self, address_or_client):
        try:
            import distributed
        except ImportError:  # pragma: no cover - dask is an optional dependency
            raise UsageError(
                "--scheduler needs dask.distributed: pip install 'drumpiv[dask]'"
            ) from None
        self._distributed = distributed
        self._own = False
        if isinstance(address_or_client, distributed.Client):
            self.client = address_or_client
        elif isinstance(address_or_client, str):
            try:
                self.client = distributed.Client(address_or_client, timeout="5s")
            except (OSError, TimeoutError) as exc:
                raise InputError(
                    f"cannot reach the dask scheduler at {address_or_client}: {exc}"
                ) from None
            self._own = True
        else:  # a cluster object (LocalCluster, SLURMCluster, ...)
            self.client = distributed.Client(address_or_client)
            self._own = True

    @property
    def n_workers(self) -> int:
        info = self.client.scheduler_info()
        n = sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values())
        return max(1, n)

    def submit(self, fn, /, *args, **kwargs):
        return self.client.submit(fn, *args, pure=False, **kwargs)

    def as_completed(self, futures):
        return self._distributed.as_completed(list(futures))

    def cancel(self, futures):
        futures = list(futures)
        if futures:
            self.client.cancel(futures)

    def close(self) -> None:
        if self._own:
            self.client.close()


def make_executor(*, jobs: int = 1, scheduler=None) -> Executor:
    """The executor the CLI options ask for.

    Parameters
    ----------
    jobs : int
        Local worker processes (1 = in this process, 0 = one per core); ignored with a scheduler.
    scheduler : str or distributed.Client, optional
        A dask.distributed scheduler address or client.

    Returns
    -------
    Executor
    """
    if scheduler is not None:
        return DaskExecutor(scheduler)
    if jobs < 0:
        raise UsageError(f"--jobs must be >= 0, got {jobs}")
    if jobs == 1:
        return SerialExecutor()
    return LocalExecutor(jobs)
