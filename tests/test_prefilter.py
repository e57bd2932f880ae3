"""The strips' pre-filters (drumpiv.piv.prefilter) and their PIV settings."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from drumpiv.piv import prefilter
from drumpiv.piv.strip import PIVSettings


def _texture(shape, grain_px, seed=0):
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.normal(0, 1, shape).astype(np.float32), (0, 0), grain_px / 4)


def test_high_pass_removes_a_gradient_over_the_bed_and_keeps_the_grains():
    h, w, d = 96, 160, 16.0
    tex = 40 * _texture((h, w), d)
    ramp = np.linspace(0, 120, w, dtype=np.float32)[None, :] * np.ones((h, 1), np.float32)
    mask = np.zeros((h, w), np.uint8)
    mask[20:, :] = 1  # above row 20: a bright empty drum that must not leak into the bed
    img = np.where(mask > 0, 60 + tex + ramp, 250).astype(np.float32)
    out = prefilter.high_pass(img, mask, 1.0 * d)
    bed = mask > 0
    inner = bed.copy()
    inner[:, :24] = inner[:, -24:] = False
    # the gradient (120 grey levels across) is gone: what is left is the texture's scale
    resid = out[inner] - (tex[inner] - tex[inner].mean())
    assert abs(np.polyfit(np.nonzero(inner)[1], out[inner], 1)[0]) * w < 5
    assert np.corrcoef(out[inner], tex[inner])[0, 1] > 0.9
    assert np.std(resid) < 0.5 * np.std(tex[inner])
    # no band along the edge of the bed from the empty drum (a plain blur leaks +190 there)
    assert abs(out[20:24][:, 24:-24].mean()) < 10


def test_cap_intensity_caps_a_saturated_spot():
    h, w = 64, 64
    img = (100 + 20 * _texture((h, w), 16)).astype(np.float32)
    yy, xx = np.mgrid[:h, :w]
    spot = 400 * np.exp(-((xx - 32) ** 2 + (yy - 32) ** 2) / 50.0)
    img = np.minimum(img + spot, 255).astype(np.float32)
    mask = np.ones((h, w), np.uint8)
    out = prefilter.cap_intensity(img, mask, 2.0)
    vals = img.ravel()
    assert out.max() == pytest.approx(np.median(vals) + 2 * np.std(vals), rel=1e-5)
    far = (xx - 32) ** 2 + (yy - 32) ** 2 > 30**2
    np.testing.assert_array_equal(out[far & (img < out.max())], img[far & (img < out.max())])


@pytest.mark.parametrize("kw", [{"high_pass_d": 0.0}, {"high_pass_d": -1.0},
                                {"intensity_cap_std": 0.0}])
def test_prefilter_settings_must_be_positive(kw):
    with pytest.raises(ValueError):
        PIVSettings(**kw)


def test_prefilters_reject_bad_parameters():
    img = np.zeros((8, 8), np.float32)
    with pytest.raises(ValueError):
        prefilter.high_pass(img, img, 0.0)
    with pytest.raises(ValueError):
        prefilter.cap_intensity(img, img, -1.0)


def test_bed_measured_still_for_a_turning_drum_is_refused():
    from types import SimpleNamespace

    from drumpiv.pipeline.unknowns import bed_still_message

    given = 0.354  # 3.38 rpm
    # random scene 019's measure: 0.0096 +- 0.027 rpm
    still = SimpleNamespace(omega_rad_s=0.001005, omega_err_rad_s=0.00283)
    assert "bed_still" in bed_still_message(given, still)
    # an 8.7 % mismatch (random scene 000) is a warning, not a refusal
    moving = SimpleNamespace(omega_rad_s=0.5634, omega_err_rad_s=0.0157)
    assert bed_still_message(0.6124, moving) is None
    assert bed_still_message(None, still) is None
    assert bed_still_message(given, None) is None
