"""File input and output: atomic writes, JSON, CSV, and checksums.

Only ``pipeline``, ``batch``, ``io`` and ``cli`` touch files. Every result file is written
atomically (to a temporary file in the same folder, then renamed) so that an interrupted
run never leaves a half-written file that looks like a result.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from drumpiv.errors import InputError

if TYPE_CHECKING:  # pandas only for the annotation: the workers' figures need io, not pandas
    import pandas as pd

try:  # POSIX advisory locks; on other systems the output lock is a no-op
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None

__all__ = [
    "atomic_path",
    "write_netcdf",
    "output_lock",
    "OutputBusy",
    "write_json",
    "read_json",
    "write_csv",
    "file_sha256",
    "to_jsonable",
]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only on success.

    Examples
    --------
    >>> with atomic_path("out.csv") as tmp:  # doctest: +SKIP
    ...     df.to_csv(tmp)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        # mkstemp makes the file private (0600); a result file gets the usual mode (umask).
        umask = os.umask(0)
        os.umask(umask)
        if tmp.exists():
            os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_netcdf(ds, path: str | os.PathLike, encoding: dict | None = None) -> Path:
    """Write the xarray Dataset ``ds`` to ``path`` (netCDF-4 through h5netcdf), atomically.

    xarray's ``to_netcdf`` asks dask which scheduler is active, and to know whether it is a
    dask.distributed ``Client`` it imports dask.distributed: 0.18 s of CPU and some 300
    modules (tornado, msgpack, psutil...) per ``analyze``, taken from the workers. No client
    can exist in a process that has not imported ``distributed``, so there the write runs with
    it hidden (xarray's import of it fails, which it takes for "no client": the truth); with
    ``distributed`` imported (a batch on a dask scheduler) it is the plain ``to_netcdf``.
    """
    import sys

    path = Path(path)
    hide = "distributed" not in sys.modules
    with atomic_path(path) as tmp:
        if hide:
            sys.modules["distributed"] = None  # an import of it now raises ImportError
        try:
            ds.to_netcdf(tmp, engine="h5netcdf", encoding=encoding)
        finally:
            if hide and sys.modules.get("distributed", 0) is None:
                del sys.modules["distributed"]
    return path


class OutputBusy(InputError):
    """Another drumpiv process is writing into the same output folder."""


_HELD_LOCKS: dict[str, list] = {}  # lock path -> [open file, depth] held by this process


def _lock_path(folder: Path) -> Path:
    # beside the folder, not inside it: a run that fails must leave no folder behind
    return folder.parent / f".{folder.name}.drumpiv-lock"


@contextlib.contextmanager
def output_lock(folder: str | os.PathLike) -> Iterator[Path]:
    """Hold an exclusive lock on an output folder for the duration of the block.

    Two drumpiv runs writing into one folder would leave a mix of both; with the lock the second
    refuses at once (:class:`OutputBusy`, exit 1) and names the process that holds it. The lock
    is ``fcntl.flock`` on a hidden file beside the folder, so the system releases it when the
    holder exits, however it exits (a ``kill -9`` leaves no stale lock). Re-entrant within one
    process (the CLI holds it for the whole command; :func:`drumpiv.pipeline.outputs.write_outputs`
    takes it again).
    """
    folder = Path(folder).absolute()
    lock = _lock_path(folder)
    key = str(lock)
    if key in _HELD_LOCKS:
        _HELD_LOCKS[key][1] += 1
        try:
            yield folder
        finally:
            _HELD_LOCKS[key][1] -= 1
        return
    lock.parent.mkdir(parents=True, exist_ok=True)
    fh = open(lock, "a+")  # noqa: SIM115 - held open for the lock's lifetime
    try:
        if fcntl is not None:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                fh.seek(0)
                holder = fh.read().strip() or "unknown"
                raise OutputBusy(
                    f"{folder} is being written by another drumpiv run ({holder}); wait for "
                    "it to finish or choose another --out. Nothing was written."
                ) from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()}")
        fh.flush()
        _HELD_LOCKS[key] = [fh, 1]
        try:
            yield folder
        finally:
            del _HELD_LOCKS[key]
    finally:
        fh.close()  # releases the flock


def to_jsonable(obj: Any) -> Any:
    """Convert numpy scalars/arrays, paths and dataclass-like objects to plain JSON types.

    Non-finite floats become ``None`` (JSON has no NaN), so a missing value reads as null.
    """
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "__dataclass_fields__"):
        return to_jsonable({k: getattr(obj, k) for k in obj.__dataclass_fields__})
    return obj


def write_json(path: str | os.PathLike, data: Any) -> Path:
    """Write ``data`` as indented JSON, atomically. Returns the path written."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(to_jsonable(data), indent=2, sort_keys=False) + "\n")
    return path


def read_json(path: str | os.PathLike) -> Any:
    """Read a JSON file."""
    return json.loads(Path(path).read_text())


def write_csv(path: str | os.PathLike, table: pd.DataFrame, float_format: str = "%.9g") -> Path:
    """Write a table as CSV without its index, atomically. Returns the path written."""
    path = Path(path)
    with atomic_path(path) as tmp:
        table.to_csv(tmp, index=False, float_format=float_format)
    return path


def file_sha256(path: str | os.PathLike, chunk_bytes: int = 1 << 20) -> str:
    """SHA-256 of a file (or of every file of a folder, in sorted order), streamed."""
    path = Path(path)
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for f in files:
        if path.is_dir():
            h.update(str(f.relative_to(path)).encode())
        with open(f, "rb") as fh:
            while chunk := fh.read(chunk_bytes):
                h.update(chunk)
    return h.hexdigest()
