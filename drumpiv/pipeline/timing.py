"""Where the time of an `analyze` run goes: the stages recorded in ``run.json["timings"]``.

``run.json`` gets one number per stage so that the next person sees at once what costs, without
a profiler: ``startup_s`` (process start to the first video), per video ``open_s``, ``drum_s``,
``sampling_s``, ``pass_s`` (wall seconds) and, inside the pass, ``decode_s`` (the decoder
thread), ``surface_s``, ``strip_s`` (resampling into the strip), ``correlation_s``,
``validation_s``, ``accumulate_s``: CPU seconds of the threads that did them
(:func:`time.thread_time`), summed over the workers, so that a loaded machine does not inflate
them and two busy workers add up to about twice the wall time of the pass; ``transfer_s``
(the workers' wall time not spent in chunks: moving work and results, idle workers), then
``fit_s``, ``outputs_s`` and ``figures_s`` (wall).
"""

from __future__ import annotations

import os

__all__ = ["process_age_s", "STAGE_DOC"]

#: What each stage of ``run.json["timings"]["stages"]`` holds.
STAGE_DOC = {
    "startup_s": "process start to the analysis (the command line only: imports, settings)",
    "open_s": "opening the videos: probe, timestamps, colour mapping",
    "drum_s": "finding the drum (mean image and rim) or reading the calibration",
    "sampling_s": "surfaces and glare on the sampled frames before the pass",
    "pass_s": "the streaming pass (wall): decode, surface, PIV, accumulation",
    "decode_s": "CPU: decoding the frames (the decoder thread, overlapped with the rest)",
    "repeat_check_s": "CPU: comparing each frame with the one before it (repeated frames)",
    "surface_s": "CPU: free surface per frame (summed over workers)",
    "strip_s": "CPU: resampling each pair into the surface-frame strip (summed over workers)",
    "correlation_s": "CPU: correlation maps and peaks, all passes (summed over workers)",
    "validation_s": "CPU: validation, replacement, predictor, deformation (summed over workers)",
    "accumulate_s": "CPU: binning the vectors into the profile accumulators (summed)",
    "transfer_s": "waiting for workers' results beyond their compute (IPC, idle workers)",
    "fit_s": "the model fit",
    "outputs_s": "writing the tables and netCDF files",
    "figures_s": "the figures",
}


def process_age_s() -> float:
    """Seconds since this process started (Linux ``/proc``; NaN elsewhere).

    Python's own start-up and imports happen before any of drumpiv's code can take a time, so
    the age of the process is the honest start of the clock.
    """
    try:
        with open("/proc/self/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        start_ticks = float(fields[19])  # field 22 of proc(5), counted after the name
        with open("/proc/uptime") as f:
            uptime_s = float(f.read().split()[0])
        return uptime_s - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


