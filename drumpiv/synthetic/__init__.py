"""Videos whose truth is known, drawn apart from the analyzer.

================  ====================================================================
:mod:`.synth`     an analytic flow: grains advected by the model's exact v_x(z)
                  (``drumpiv synth``), with the continuum, grain-centre and texture truths
:mod:`.drawing`   the drawing ``synth`` and :mod:`drumpiv.dem.render` share: background,
                  shading, frame writers, the exact calibration beside a video
:mod:`.labcam`    lab-camera stressor scenes (rims, light, glare, colour, H.264, a rolled
                  camera ...), drawn with none of drumpiv's drawing or model code
================  ====================================================================
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submodules=["drawing", "labcam", "synth"],
    submod_attrs={
        "synth": [
            "SynthParams",
            "iter_synth_frames",
            "synth_truth",
            "write_synth_video",
            "drum_frame",
        ],
        "drawing": ["write_frames"],
        "labcam": ["LabScene", "stressor_scene", "write_lab_video"],
    },
)
