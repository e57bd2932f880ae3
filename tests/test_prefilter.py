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


def _grains(shape, grain_px, seed):
    """A bed of bright grains on a dark back (0..~200 grey levels, uint8 range)."""
    t = _texture(shape, grain_px, seed)
    return np.clip(60 + 400 * t, 0, 200).astype(np.float32)


def test_static_light_recovers_a_spot_over_a_moving_bed_and_leaves_a_still_bed():
    h, w, d = 120, 200, 14.0
    yy, xx = np.mgrid[:h, :w]
    spot = 50.0 * np.exp(-((xx - 60) ** 2 + (yy - 60) ** 2) / (2 * 5.0**2))  # glare, 5 px
    still = xx >= 130  # right part: grains that do not move (the zero-velocity depth)
    still_bed = _grains((h, w), d, seed=99)
    frames = []
    for t in range(25):  # the bed on the left is fresh grains in every sampled frame
        bed = np.where(still, still_bed, _grains((h, w), d, seed=t))
        frames.append(np.clip(bed + spot, 0, 255).astype(np.uint8))
    interior = np.ones((h, w), bool)
    est = prefilter.static_light(frames, interior, d)
    assert est is not None and est.dtype == np.uint8
    core = np.hypot(xx - 60, yy - 60) < 3
    # the spot is found to within 20 % over the moving bed
    assert abs(float(est[core].mean()) - float(spot[core].mean())) < 0.2 * spot[core].mean()
    # the still grains' texture is not taken for static light (their minimum is their texture:
    # up to 200 grey levels; weighted away by their temporal deviation, noise-free here)
    assert est[still & (xx > 140)].max() <= 1
    # away from the spot the moving bed's estimate is the back's level
    far = ~still & (np.hypot(xx - 60, yy - 60) > 20) & (xx < 115)
    assert np.median(est[far]) <= 1 and est[far].mean() < 5  # (p95 20: few grains passed)
    # removing it: the frame minus the estimate, saturated at zero, same dtype
    out = prefilter.remove_static(frames[0], est)
    assert out.dtype == np.uint8 and out[core].mean() < frames[0][core].mean() - 30
    assert prefilter.remove_static(frames[0], None) is frames[0]


def test_static_light_needs_frames():
    f = np.zeros((32, 32), np.uint8)
    assert prefilter.static_light([f] * 4, np.ones((32, 32), bool), 8.0) is None
    assert PIVSettings().static_light is False
