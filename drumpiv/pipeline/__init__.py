"""``analyze`` from videos to results, as plain steps (trackpy-like).

1. :func:`locate_drum` (:mod:`.locate`) -- the drum from a calibration file, a rim by hand or
   the mean image; surfaces sampled across the video.
2. :func:`measure_video` (:mod:`.measure`) -- one streaming pass over the frames: the surface
   in every frame and the PIV of every pair in Sigma, in chunks on a worker pool
   (:mod:`.pool`, :mod:`._pairs`, :mod:`._ensemble`).
3. :func:`combine_runs` (:mod:`.combine`) -- the repeats of one condition.
4. :func:`fit_condition` (:mod:`.combine`) -- the model, xi and k fixed.
5. :func:`write_outputs` (:mod:`.outputs`) -- the files of the contract, figures planned by
   :mod:`.figure_plan`.

:func:`analyze` (:mod:`.run`) runs 1-4; :class:`AnalyzeSettings` (:mod:`.settings`) holds
every choice. Beside the chain: :mod:`.calibrate` (``drumpiv calibrate``), :mod:`.vectors`
(another tool's vector files measured instead of a video), :mod:`.timing`; before the pass,
:mod:`.unknowns` and :mod:`.drum_speed` read from the video what the settings do not give
(the grain diameter) and what they are checked against (Omega). The package is
named ``pipeline``, not ``analyze``, so that it never shadows a function ``drumpiv.analyze``.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submodules=[
        "calibrate",
        "combine",
        "drum_speed",
        "figure_plan",
        "locate",
        "measure",
        "outputs",
        "pool",
        "run",
        "settings",
        "timing",
        "unknowns",
        "vectors",
    ],
    submod_attrs={
        "settings": ["AnalyzeSettings"],
        "locate": ["DrumLocation", "locate_drum"],
        "measure": ["VideoResult", "measure_video"],
        "combine": ["ConditionResult", "combine_runs", "fit_condition"],
        "run": ["AnalyzeResult", "analyze"],
        "outputs": ["write_outputs", "to_xarray", "run_warnings"],
        "pool": ["worker_pool"],
        "calibrate": ["CalibrationRun", "calibrate_video"],
        "vectors": ["measure_vectors", "read_vector_fields"],
        "drum_speed": ["measure_drum_speed"],
    },
)
