"""The output stage's heavy imports (xarray, h5netcdf, dask, scipy.stats), started on a thread
while the workers measure, so that writing the outputs does not wait for them.
"""

from __future__ import annotations

import threading

#: What the fit (scipy.stats, 0.5 s) and writing
#: analysis.nc import: over a second, most of it xarray asking whether dask is installed (it
#: imports dask.array, and dask the distributed scheduler where installed, to know).
OUTPUT_MODULES = ("drumpiv.model.fit", "xarray", "h5netcdf", "dask.array",
                  "distributed")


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
