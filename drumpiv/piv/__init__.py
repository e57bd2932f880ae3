"""Stage 3, the velocity: frame pairs and their surface in, v_x(z) in the slice Sigma out.

Takes a pair of frames, the drum and the surface line of each; gives the vectors of the slice
Sigma in the surface frame (masked multipass PIV on a strip cut along Sigma), their streaming
profile per bin of z, and, across a video, the ensemble correlation and the whole-bed field.

====================  =================================================================
:mod:`.strip`         PIV in Sigma: :func:`extract_strip`, :func:`measure_strip`
:mod:`.ensemble`      correlation maps summed over the pairs (``--mode ensemble``)
:mod:`.profile`       the streaming bin accumulator and :class:`Profile`, repeats combined
:mod:`.config`        the ``[piv]`` table: OpenPIV's names, checked
:mod:`.full_field`    the whole-bed field every Nth pair (``--full-field``)
:mod:`.drum_speed`    Omega from the deep bed, which turns with the drum
:mod:`._correlation`  correlation kernels (private)
:mod:`._kernels`      the validation's numba kernels (private)
:mod:`._shear_pair`   a sheared grain texture for the PIV tests (private)
====================  =================================================================
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submodules=["config", "drum_speed", "ensemble", "full_field", "profile", "strip"],
    submod_attrs={
        "strip": [
            "PIVSettings",
            "SliceField",
            "extract_strip",
            "measure_strip",
            "measure_slice",
            "piv_pair",
            "window_sizes_for_grain",
        ],
        "ensemble": ["EnsembleAccumulator", "ensemble_result"],
        "profile": ["Profile", "ProfileAccumulator", "combine_repeats", "check_profile"],
        "config": ["read_piv_config", "piv_settings_from_table"],
        "full_field": ["measure_full_field", "FullFieldResult", "write_full_field"],
        "drum_speed": ["DrumSpeed", "drum_speed_from_strips"],
    },
)
