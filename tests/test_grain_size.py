"""The grain diameter read from the bed's texture (issue #20), against the generators' truth.

The estimator's constant (:data:`drumpiv.surface.grain_size.PEAK_TO_DIAMETER`) was calibrated
on drumpiv's synthetic drums and a filmed DEM run; here it is held to the issue's 10 % on
synthetic drums of two grain sizes (the accuracy record's 27 px and the CI's 14 px). The filmed
DEM run is held to it in tests/test_regression.py (its film is made there).
"""

from __future__ import annotations

import numpy as np
import pytest
from _videos import small_synth_params

from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.surface.detect import detect_surface
from drumpiv.surface.grain_size import autocorrelation_profile, estimate_grain_diameter

BAR = 0.10


def _estimate(frames, drum):
    lines = [detect_surface(f, drum, grain_diameter_m=None) for f in frames]
    return estimate_grain_diameter(frames, drum, lines)


@pytest.mark.parametrize("size", [(400, 400), (960, 720)], ids=["14px", "27px"])
def test_grain_diameter_of_a_synthetic_drum(size):
    from drumpiv.synthetic.synth import iter_synth_frames

    w, h = size
    p = small_synth_params(width_px=w, height_px=h, duration_s=0.2)
    frames = [f for i, f in enumerate(iter_synth_frames(p)) if i % 3 == 0]
    drum = DrumFrame(p.center, p.radius_px, 1.0 / p.px_per_m)
    est = _estimate(frames, drum)
    assert est is not None
    err = est.d_m / p.d_m - 1
    assert abs(err) <= BAR, f"d off by {100 * err:+.1f} % ({est.d_px:.1f} px for {p.d_px:.1f})"
    assert abs(est.d_m - p.d_m) <= 2 * est.d_err_m  # the uncertainty covers the error


def test_a_sparse_packing_reads_larger():
    """The estimate follows the packing's neighbour distance: grains spaced a full diameter
    apart at least (random sequential addition, ~0.55 of the plane) read ~25 % larger than a
    dense bed's. Lab and DEM beds are dense; this documents the estimator's assumption."""
    from _demfake import make_states

    from drumpiv.dem.render import RenderSettings, camera_for, iter_rendered_frames

    ds = make_states(R_m=0.04, r_mean_m=1.0e-3, n_states=4)
    settings = RenderSettings(width=720, height=720)
    drum = camera_for(0.04, settings)
    est = _estimate(list(iter_rendered_frames(ds, settings)), drum)
    assert est.d_m / 2.0e-3 - 1 > 0.15


def test_autocorrelation_of_a_flat_image_has_no_peak():
    img = np.full((64, 64), 100.0)
    p = autocorrelation_profile(img + np.random.default_rng(0).normal(0, 1e-9, img.shape),
                                np.ones((64, 64), bool), 16)
    assert p[0] == pytest.approx(1.0)
