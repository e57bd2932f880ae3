"""The output stage's heavy imports (the fit's scipy.optimize, xarray, h5netcdf), started on a
thread while the workers measure, so that writing the outputs does not wait for them.
"""

from __future__ import annotations

import threading

#: What the fit and writing analysis.nc import (xarray imports dask.array when it makes its
#: first variable). Not dask.distributed: xarray's ``to_netcdf`` imported it only to ask
#: whether a dask client is active, 0.18 s of CPU taken from the workers here;
#: :func:`drumpiv.io.write_netcdf` writes without it. Nor scipy.stats (0.33 s): the fit
#: takes its one F quantile from scipy.special.
OUTPUT_MODULES = ("drumpiv.model.fit", "xarray", "h5netcdf", "dask.array")


def _preload_output_modules() -> None:
    """Import :data:`OUTPUT_MODULES` on a thread while the workers measure (once).

    With workers, this process mostly waits for their results during the pass; the imports
    the outputs need then cost no wall time instead of a second at the end. Started earlier,
    the thread's imports held the GIL against the drum detection (measured: 1.0 -> 2-3 s).
    """
    import importlib
    import sys

    if all(name in sys.modules for name in OUTPUT_MODULES):
        return

    def _load():
        for name in OUTPUT_MODULES:
            try:
                importlib.import_module(name)
            except Exception:  # noqa: BLE001
                # not installed (dask): the output stage imports what it needs itself, and
                # raises there if it must (an exception left to this thread would be reported
                # as unhandled)
                pass

    # Not a daemon: a run that stops early (a refusal, an error) would otherwise end the
    # interpreter while this thread is inside a C extension's import, and finalisation under
    # it segfaults (random scene 018: the refusal printed, then exit -11). The interpreter
    # waits for it instead, at most the imports' second.
    threading.Thread(target=_load, name="drumpiv-preload", daemon=False).start()
