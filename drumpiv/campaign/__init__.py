"""Campaigns: many runs, one table. A manifest of videos (or DEM configurations) in, the
per-condition results, the global k and the paper's figures out.

================  ====================================================================
:mod:`.batch`     ``drumpiv batch``: manifest, cache, repeats, global k, results.csv
:mod:`.setup`     the set-up file ``drumpiv.toml``: found, read, merged; ``drumpiv init``
:mod:`.simulate`  ``drumpiv simulate``: DEM runs into folders, one or a sweep
:mod:`.executors` where the runs go: serial, local processes or dask.distributed
:mod:`.report`    the campaign's markdown report
================  ====================================================================
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submodules=["batch", "executors", "report", "setup", "simulate"],
    submod_attrs={
        "batch": ["run_batch", "read_manifest", "BatchResult"],
        "simulate": ["simulate_to_folder", "simulate_sweep"],
        "executors": ["make_executor", "SerialExecutor", "LocalExecutor", "DaskExecutor"],
        "report": ["write_report"],
        "setup": ["find_setup", "read_setup", "merge_options", "analyze_settings", "write_setup"],
    },
)
