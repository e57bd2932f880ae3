"""The Sigma mask follows the local surface: a chord line above the bed at Sigma (the envelope
of a curved surface's ends) must not make PIV windows of empty drum count as bed."""

import numpy as np

from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.piv import strip as piv
from drumpiv.piv._shear_pair import shear_profile_px, sheared_drum_pair

M_PER_PX = 1e-4
R_PX = 200.0
D_PX = 20.0
DRUM = DrumFrame((240.0, 240.0), R_PX, M_PER_PX)


def test_sigma_mask_top_is_the_local_height_not_the_chord():
    H_px = 0.9 * R_PX  # the bed's true height at Sigma
    chord_H_px = H_px + 2.0 * D_PX  # the chord line sits two diameters above it
    theta = np.deg2rad(30.0)
    a, b = sheared_drum_pair(
        drum=DRUM,
        theta_rad=theta,
        rotation="cw",
        H_px=H_px,
        d_px=D_PX,
        profile=lambda z: shear_profile_px(z, H_px),
        seed=3,
    )
    kw = dict(
        drum=DRUM,
        theta_rad=theta,
        rotation="cw",
        c_m=(R_PX - chord_H_px) * M_PER_PX,
        d_m=D_PX * M_PER_PX,
        dt_s=1.0,
        slice_width_m=6 * D_PX * M_PER_PX,
    )
    chord = piv.measure_slice(a, b, **kw)
    local = piv.measure_slice(a, b, **kw, H_sigma_m=H_px * M_PER_PX)
    z_chord = chord.z_m / M_PER_PX
    z_local = local.z_m / M_PER_PX
    # with the chord, windows centred up to ~2 d above the bed count as bed ...
    assert z_chord.max() > H_px + D_PX
    # ... with the local height, none is centred above the bed's surface
    assert z_local.max() <= H_px + 0.5
    # and the top vectors are right (within 5 % of the surface speed)
    v_top = np.abs(shear_profile_px(np.array([H_px]), H_px))[0]
    top = local.valid & (z_local > H_px - D_PX)
    assert top.sum() >= 3
    err = local.vx_m_s[top] / M_PER_PX - shear_profile_px(z_local[top], H_px)
    assert np.sqrt(np.mean(err**2)) < 0.05 * v_top
    # a NaN local height falls back to the chord
    nan = piv.measure_slice(a, b, **kw, H_sigma_m=float("nan"))
    assert np.array_equal(nan.z_m, chord.z_m)
