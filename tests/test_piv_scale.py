"""drumpiv.piv.strip on grains that are large in pixels (1080p, 4K): the strip sampled at
<= 28 px/grain.

On 81 px grains (a 4K synth video) every first-pass vector failed the signal-to-noise test (the
second peak, sought 3 px from the first, sits on the same ~80 px wide peak) and the last pass,
searching +-4 px around a zero predictor, could not reach 37 px/frame: 2 % valid vectors.
docs/piv.md, "Large grains in pixels".
"""

from __future__ import annotations

import numpy as np
import pytest
from _accuracy import SynthCase, failures, make_video, run_analyze, score

from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.piv import strip as piv
from drumpiv.piv._shear_pair import shear_profile_px, sheared_drum_pair


def test_strip_scale_follows_the_grain_size_only_when_the_windows_do():
    s = piv.PIVSettings()
    assert piv.strip_scale(s, 20.0) == 1.0
    assert piv.strip_scale(s, 28.0) == 1.0
    assert piv.strip_scale(s, 81.5) == pytest.approx(28.0 / 81.5)
    assert piv.strip_scale(piv.PIVSettings(strip_grain_px=None), 81.5) == 1.0
    assert piv.strip_scale(piv.PIVSettings(surface_frame=False), 81.5) == 1.0
    explicit = piv.PIVSettings(window_sizes=((32, 64), (16, 64)), overlaps=((16, 32), (8, 0)))
    assert piv.strip_scale(explicit, 81.5) == 1.0
    d = s.to_dict(grain_px=81.5)
    assert d["strip_scale"] == pytest.approx(28.0 / 81.5)
    # the windows recorded are those used, in strip pixels (those of 28 px grains)
    assert d["window_sizes"] == [list(w) for w in piv.window_sizes_for_grain(28.0, 2)[0]]
    assert s.to_dict(grain_px=20.0)["strip_scale"] == 1.0
    with pytest.raises(ValueError):
        piv.PIVSettings(strip_grain_px=2.0)


K = 3  # the shear test field of tests/test_piv.py (d = 20 px, R = 200 px) at 3x the pixels


def _big_pairs(n):
    R, d, m = 200.0 * K, 20.0 * K, 1e-4 / K
    H = 0.9 * R
    drum = DrumFrame((240.0 * K, 240.0 * K), R, m)
    prof = lambda z: shear_profile_px(z, H, u_wall=-1.0 * K, u_top=6.0 * K)  # noqa: E731
    theta = np.deg2rad(30.0)
    pairs = [
        sheared_drum_pair(image_shape=(480 * K, 480 * K), drum=drum, theta_rad=theta,
                          rotation="cw", H_px=H, d_px=d, profile=prof, seed=s)
        for s in range(n)
    ]
    kw = dict(drum=drum, theta_rad=theta, rotation="cw", c_m=(R - H) * m, d_m=d * m, dt_s=1.0,
              slice_width_m=6 * d * m)
    return pairs, kw, prof, H, d, m


def _measure(pairs, kw, prof, H, d, m, settings):
    zs, vs = [], []
    n_valid = n_total = 0
    for a, b in pairs:
        f = piv.measure_slice(a, b, **kw, settings=settings)
        assert np.all(np.abs(f.x_s_m) <= 3 * d * m + 1e-9)
        n_valid += int(f.valid.sum())
        n_total += f.n_total
        zs.append(f.z_m[f.valid] / m)
        vs.append(f.vx_m_s[f.valid] / m)
    z, v = np.concatenate(zs), np.concatenate(vs)
    edges = np.arange(0.0, H + 1e-9, d / 2)
    idx = np.digitize(z, edges) - 1
    nb = len(edges) - 1
    ok = (idx >= 0) & (idx < nb)
    c = np.bincount(idx[ok], minlength=nb)
    with np.errstate(invalid="ignore"):
        zc = np.bincount(idx[ok], z[ok], minlength=nb) / c
        vb = np.bincount(idx[ok], v[ok], minlength=nb) / c
    vmax = np.abs(prof(np.linspace(0, H, 200))).max()
    err = (vb - prof(zc)) / vmax
    centres = 0.5 * (edges[:-1] + edges[1:])
    band = (centres > 0.05 * H) & (centres < 0.92 * H)
    return n_valid / max(n_total, 1), err, band


def test_large_grains_measured_on_a_coarser_strip():
    pairs, kw, prof, H, d, m = _big_pairs(2)
    valid, err, band = _measure(pairs, kw, prof, H, d, m, piv.PIVSettings())
    # measured (3 pairs): 90 % valid, bin RMS 0.6 % of max|v|, top bins +2.1 %, +3.1 %
    assert valid > 0.8
    assert np.all(np.isfinite(err[band]))
    assert np.sqrt(np.mean(err[band] ** 2)) < 0.02
    assert np.all(np.abs(err[-2:]) < 0.05), err[-2:]
    # the full-resolution strip, as before: most vectors rejected (measured 23 %)
    valid_full, _, _ = _measure(pairs[:1], kw, prof, H, d, m,
                                piv.PIVSettings(strip_grain_px=None))
    assert valid_full < 0.5


@pytest.mark.slow
@pytest.mark.parametrize("size", [(1920, 1080), (3840, 2160)], ids=["1080p", "4k"])
def test_synth_video_at_1080p_and_4k_meets_the_design_bars(tmp_path, size):
    case = SynthCase(f"synth-ccw-half-{size[1]}p", width_px=size[0], height_px=size[1],
                     duration_s=1.0)
    video, truth = make_video(case, tmp_path)
    fit, prof = run_analyze(video, truth, tmp_path / "out", jobs=0)
    s = score(fit, prof, truth)
    bad = failures(s)
    assert not bad, f"{case.name}: " + "; ".join(bad) + f"  (scores {s})"


def test_the_coarser_strip_maps_to_the_same_image_points_with_roll_and_ellipse():
    drum = DrumFrame((1900.3, 1080.7), 950.0, 1e-4, roll_deg=2.0, axis_ratio=0.97,
                     ellipse_angle_deg=20.0)
    scale, _, drum_s = piv._strip_px(piv.PIVSettings(), drum, 81.5e-4)
    assert scale == pytest.approx(28.0 / 81.5)
    assert drum_s.radius_m == pytest.approx(drum.radius_m)
    M_s = piv.strip_transform(drum_s, 0.5, "cw", 400.0, 100.0) / scale
    M = piv.strip_transform(drum, 0.5, "cw", 400.0 / scale, 100.0 / scale)
    for j, i in [(0.0, 0.0), (37.0, 210.0), (120.0, 5.0)]:
        np.testing.assert_allclose(M_s @ [j, i, 1.0], M @ [j / scale, i / scale, 1.0],
                                   atol=1e-9)
