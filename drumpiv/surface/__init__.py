"""Stage 2, the free surface: frames and the drum in, the surface line per frame out.

Takes greyscale frames and a :class:`~drumpiv.camera.drum_frame.DrumFrame`; gives, per frame,
the chord line (theta, c, H = R - c) and the local surface at Sigma (theta_Sigma, H_Sigma),
over a video the per-frame table, the rotation sense and the flow regime, and the glare on the
glass to exclude.

=================  ===================================================================
:mod:`.detect`     one frame -> :class:`SurfaceLine` (:func:`detect_surface`)
:mod:`.series`     a video -> the per-frame table (:func:`surface_series`), :func:`rotation_sense`
:mod:`.regime`     theta(t) -> rolling, slumping, cataracting, unsteady (:func:`classify_regime`)
:mod:`.glare`      fixed bright regions on the glass (:func:`static_glare`)
:mod:`.background` what does not move, and the surface found against it
                   (:func:`still_background`, :func:`detect_moving_surface`)
:mod:`.choice`     brightness or what moves, for a whole video (:func:`choose_detector`)
:mod:`.grain_size` the grain diameter from the bed texture (:func:`estimate_grain_diameter`)
:mod:`._kernels`   the detector's numba kernels (private)
=================  ===================================================================

A new surface criterion goes in :mod:`.detect` (see ``docs/architecture.md``); a new way of
telling the bed from the rest, beside :mod:`.background`, with its place in :mod:`.choice`.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submodules=["background", "choice", "detect", "glare", "grain_size", "regime", "series"],
    submod_attrs={
        "detect": ["SurfaceLine", "detect_surface", "chord_px"],
        "series": ["surface_series", "rotation_sense"],
        "regime": ["RegimeVerdict", "classify_regime", "REGIMES"],
        "glare": ["static_glare"],
        "background": ["StillBackground", "still_background", "detect_moving_surface"],
        "choice": ["DetectorChoice", "choose_detector"],
        "grain_size": ["GrainSize", "estimate_grain_diameter"],
    },
)
