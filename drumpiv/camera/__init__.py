"""Stage 1, the camera: frames in, the drum in metres out.

Takes a video (or an image folder, a TIFF stack, a Phantom .cine) and what the lab knows of
the set-up; gives frames as greyscale arrays with their timestamps, the drum's rim, the scale
and the camera roll (:class:`DrumFrame`), the calibration record and the user's mask.

=====================  ===============================================================
:mod:`.video`          frame sources: :func:`open_frames`, :func:`mean_image`
:mod:`.frame_ring`     a ring of frame slots in shared memory, filled by one decoder
:mod:`.drum_frame`     :class:`DrumFrame`: image <-> drum <-> surface coordinates
:mod:`.rim`            the rim on a mean image: :func:`find_rim`, :func:`detect_drum`
:mod:`.calibration`    the calibration TOML: :class:`Calibration`, read, write, validate
:mod:`.mask`           the user's ``--mask`` PNG: :func:`read_mask`, :func:`warp_mask`
=====================  ===============================================================

Nothing here knows about grains, the free surface or the flow. Imports are lazy: ``import
drumpiv.camera`` costs nothing until a name is used.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submodules=["calibration", "drum_frame", "frame_ring", "mask", "rim", "video"],
    submod_attrs={
        "video": ["FrameSource", "open_frames", "mean_image"],
        "frame_ring": ["FrameRing"],
        "drum_frame": [
            "DrumFrame",
            "ROTATIONS",
            "surface_basis",
            "surface_coordinates",
            "drum_coordinates",
            "velocity_to_surface",
        ],
        "rim": ["RimFit", "find_rim", "detect_drum"],
        "calibration": [
            "Calibration",
            "read_calibration",
            "write_calibration",
            "validate_calibration",
        ],
        "mask": ["read_mask", "warp_mask"],
    },
)
