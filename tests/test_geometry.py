"""Frames (identities) and the drum rim found on time-averaged synthetic frames."""

import numpy as np
import pytest
from _frames import drum_frame

from drumpiv.errors import InputError
from drumpiv.geometry import (
    DrumFrame,
    detect_drum,
    drum_coordinates,
    find_rim,
    rotation_from_rise,
    surface_basis,
    surface_coordinates,
)


def test_frames_round_trip_and_basis():
    d = DrumFrame(center_px=(160.0, 120.0), radius_px=100.0, m_per_px=0.001)
    X, Y = d.to_drum(260.0, 120.0)
    assert (X, Y) == pytest.approx((0.1, 0.0))
    assert d.to_drum(160.0, 20.0)[1] == pytest.approx(0.1)  # y down in the image, Y up
    x, y = d.to_image(*d.to_drum(12.3, 45.6))
    assert (x, y) == pytest.approx((12.3, 45.6))
    for rot in ("cw", "ccw"):
        e_x, e_z = surface_basis(0.5, rot)
        assert e_x @ e_z == pytest.approx(0.0)
        assert e_x[1] < 0 and e_z[1] > 0  # downhill, out of the bed
        xs, z = surface_coordinates(0.03, -0.02, 0.5, rot, 0.1)
        assert drum_coordinates(xs, z, 0.5, rot, 0.1) == pytest.approx((0.03, -0.02))
    assert rotation_from_rise(True) == "ccw" and rotation_from_rise(False) == "cw"


def _mean(n=6, **kw):
    return np.mean([drum_frame(seed=k, theta_deg=28 + 2 * k, **kw) for k in range(n)], axis=0)


@pytest.mark.parametrize("rim", ["lit", "dark"])
@pytest.mark.parametrize("c_px", [35.0, -30.0])
def test_rim_centre_and_radius_within_half_percent(rim, c_px):
    center, radius = (157.6, 123.2), 97.3
    m = _mean(center=center, radius=radius, rim=rim, c_px=c_px)
    fit = find_rim(m)
    assert np.hypot(fit.center_px[0] - center[0], fit.center_px[1] - center[1]) < 0.005 * radius
    assert fit.radius_px == pytest.approx(radius, rel=0.005)
    assert fit.support > 0.4


def test_detect_drum_scale_and_16_bit():
    m = _mean(bit_depth=16, center=(161.3, 118.7), radius=101.4)
    d = detect_drum(m, drum_diameter_m=0.28)
    assert d.radius_px == pytest.approx(101.4, rel=0.005)
    assert 2 * d.radius_px * d.m_per_px == pytest.approx(0.28)


@pytest.mark.parametrize(
    "image",
    [
        np.random.default_rng(1).normal(100, 20, (240, 320)),
        np.full((240, 320), 50.0),
        drum_frame(with_drum=False).astype(float),
    ],
    ids=["noise", "flat", "no-drum"],
)
def test_no_drum_is_an_input_error(image):
    with pytest.raises(InputError, match="no drum rim found"):
        detect_drum(image, drum_diameter_m=0.28)


def test_bad_diameter():
    with pytest.raises(InputError, match="diameter"):
        detect_drum(_mean(n=1), drum_diameter_m=-1.0)


@pytest.mark.parametrize("rim", ["lit", "dark"])
@pytest.mark.parametrize("h_over_r", [0.7, 1.3])
def test_rim_on_synth_frames(rim, h_over_r):
    """drumpiv.synth's shaded random beds (the other generator), off-centre drum."""
    from drumpiv.synth import drum_frame as synth_frame

    center, radius = (171.4, 112.9), 101.7
    frames = [
        synth_frame(
            (240, 320),
            center_px=center,
            radius_px=radius,
            theta_deg=30.0 + k,
            rotation="cw",
            h_over_r=h_over_r,
            grain_diameter_px=7.0,
            seed=k,
            rim=rim,
        )[0]
        for k in range(5)
    ]
    fit = find_rim(np.mean(frames, axis=0))
    assert np.hypot(fit.center_px[0] - center[0], fit.center_px[1] - center[1]) < 0.005 * radius
    assert fit.radius_px == pytest.approx(radius, rel=0.005)
