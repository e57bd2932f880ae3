"""Frames (identities) and the drum rim found on time-averaged synthetic frames."""

import math

import numpy as np
import pytest
from _frames import drum_frame

from drumpiv.camera.drum_frame import (
    DrumFrame,
    drum_coordinates,
    rotation_from_rise,
    surface_basis,
    surface_coordinates,
)
from drumpiv.camera.rim import detect_drum, find_rim
from drumpiv.errors import InputError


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
    """drumpiv.synthetic.synth's shaded random beds (the other generator), off-centre drum."""
    from drumpiv.synthetic.synth import drum_frame as synth_frame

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


def test_drumframe_roll_and_ellipse_round_trip_and_gravity():
    """A rolled, tilted camera: conversions invert each other, and the true horizontal in the
    drum frame appears turned counter-clockwise on screen by roll_deg (conventions.md)."""
    import math

    from drumpiv.camera.drum_frame import DrumFrame

    d = DrumFrame((400.0, 300.0), 200.0, 1e-3, roll_deg=2.5, axis_ratio=0.98,
                  ellipse_angle_deg=30.0)
    X = np.array([0.05, -0.1, 0.2])
    Y = np.array([0.01, 0.15, -0.03])
    x, y = d.to_image(X, Y)
    X2, Y2 = d.to_drum(x, y)
    np.testing.assert_allclose(X2, X, atol=1e-12)
    np.testing.assert_allclose(Y2, Y, atol=1e-12)
    # a level drum-frame segment, seen on a circular-rim camera, is tilted by +roll (y up)
    level = DrumFrame((400.0, 300.0), 200.0, 1e-3, roll_deg=2.5)
    (xa, xb), (ya, yb) = level.to_image(np.array([-0.1, 0.1]), np.array([0.0, 0.0]))
    assert math.degrees(math.atan2(-(yb - ya), xb - xa)) == pytest.approx(2.5, abs=1e-9)
    # the rim circle (radius R in the drum frame) images as an ellipse with semi-axes R, qR
    ang = np.linspace(0, 2 * np.pi, 721)
    xr, yr = d.to_image(0.2 * np.cos(ang), 0.2 * np.sin(ang))
    rr = np.hypot(xr - 400.0, yr - 300.0)
    assert rr.max() == pytest.approx(200.0, rel=1e-6)
    assert rr.min() == pytest.approx(196.0, rel=1e-6)
    # velocities: a displacement of one image pixel per dt maps through the same linear map
    u, v = d.velocity_to_drum(np.array([1.0]), np.array([0.0]), 0.5)
    xa, ya = d.to_image(0.0, 0.0)
    xb, yb = d.to_image(u[0] * 0.5, v[0] * 0.5)
    assert (float(xb - xa), float(yb - ya)) == pytest.approx((1.0, 0.0), abs=1e-12)


def test_strip_transform_follows_the_drum_frame():
    """The PIV strip's affine map agrees with DrumFrame.to_image for a rolled, tilted camera."""
    from drumpiv.camera.drum_frame import DrumFrame, drum_coordinates
    from drumpiv.piv.strip import strip_transform

    d = DrumFrame((400.0, 300.0), 200.0, 1e-3, roll_deg=-1.7, axis_ratio=0.98,
                  ellipse_angle_deg=-20.0)
    theta, rot, z_top, x0 = math.radians(31.0), "cw", 260.0, 40.0
    M = strip_transform(d, theta, rot, z_top, x0)
    j, i = np.array([0.0, 13.0, 80.0]), np.array([0.0, 50.0, 211.0])
    xs_px, z_px = j - x0, z_top - i
    X, Y = drum_coordinates(xs_px * d.m_per_px, z_px * d.m_per_px, theta, rot, d.radius_m)
    x, y = d.to_image(X, Y)
    np.testing.assert_allclose(M[0, 0] * j + M[0, 1] * i + M[0, 2], x, atol=1e-9)
    np.testing.assert_allclose(M[1, 0] * j + M[1, 1] * i + M[1, 2], y, atol=1e-9)
