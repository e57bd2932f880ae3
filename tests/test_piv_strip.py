"""drumpiv.piv.strip: measure_slice split into extract_strip (main process) and measure_strip
(worker)."""

from __future__ import annotations

import dataclasses
import pickle

import cv2
import numpy as np
import pytest

from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.errors import InputError
from drumpiv.piv import strip as piv
from drumpiv.piv._shear_pair import shear_profile_px, sheared_drum_pair

M_PER_PX = 1e-4
R_PX = 200.0
D_PX = 20.0
DRUM = DrumFrame((240.0, 240.0), R_PX, M_PER_PX)
FIELDS = ("x_s_m", "z_m", "vx_m_s", "vz_m_s", "valid", "s2n", "n_rejected", "n_total")


def _old_measure_slice(a, b, *, drum, theta_rad, rotation, c_m, d_m, dt_s, slice_width_m,
                       settings=piv.PIVSettings(), H_sigma_m=None, excluded=None):
    """Frozen copy of the one-call path of measure_slice (surface frame) before the split
    (main 94f0029): strip, mask, layouts, multipass and the conversion, inline."""
    import math

    a, b = np.asarray(a), np.asarray(b)
    scale, settings, drum = piv._strip_px(settings, drum, d_m)
    m_per_px = drum.m_per_px
    R_px = drum.radius_px
    H_px = R_px - c_m / m_per_px
    if H_sigma_m is not None and math.isfinite(H_sigma_m) and 0 < H_sigma_m / m_per_px <= 2 * R_px:
        H_px = H_sigma_m / m_per_px
    half_w = 0.5 * slice_width_m / m_per_px
    bound = piv._bound(settings, dt_s / m_per_px)
    n_rows, n_cols, x0, z_top = piv._strip_geometry(settings, H_px, half_w)
    M = piv.strip_transform(drum, theta_rad, rotation, z_top, x0) / scale
    flag = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    src_a = a if a.dtype in (np.uint8, np.float32) else a.astype(np.float32)
    src_b = b if b.dtype in (np.uint8, np.float32) else b.astype(np.float32)
    (src_a, src_b), M_src = piv._area_presample((src_a, src_b), M, (n_cols, n_rows), scale)
    sa = cv2.warpAffine(src_a, M_src, (n_cols, n_rows), flags=flag).astype(np.float32)
    sb = cv2.warpAffine(src_b, M_src, (n_cols, n_rows), flags=flag).astype(np.float32)
    xs = np.arange(n_cols) - x0
    zs = z_top - np.arange(n_rows)
    r_in = drum.radius_px - settings.wall_margin_px
    mask = (xs[None, :] ** 2 + (zs[:, None] - drum.radius_px) ** 2 <= r_in**2) & (
        zs[:, None] <= H_px - settings.surface_margin_px
    )
    jj, ii = np.meshgrid(np.arange(n_cols, dtype=float), np.arange(n_rows, dtype=float))
    xi = M[0, 0] * jj + M[0, 1] * ii + M[0, 2]
    yi = M[1, 0] * jj + M[1, 1] * ii + M[1, 2]
    ny, nx = a.shape
    mask &= (xi >= 0) & (yi >= 0) & (xi <= nx - 1) & (yi <= ny - 1)
    if excluded is not None:
        from drumpiv.camera.mask import warp_mask

        mask &= ~warp_mask(excluded, M, (n_cols, n_rows))
    mask = mask.astype(np.uint8)
    layouts = piv._strip_layouts(settings, n_rows, n_cols, x0, z_top, H_px, half_w)
    # (since 94f0029 the first pass may correlate binned images: settings.first_pass_bin)
    fld = piv._multipass(
        sa, sb, mask, settings, layouts, bound, detrend_rows=True,
        first_bin=settings.first_pass_bin,
    )
    x_s, z = fld.x_px - x0, z_top - fld.y_px
    keep = fld.in_bed & (np.abs(x_s) <= half_w + 0.5)
    valid = fld.valid[keep]
    return piv.SliceField(
        x_s_m=x_s[keep] * m_per_px,
        z_m=z[keep] * m_per_px,
        vx_m_s=np.asarray(fld.u_px[keep] * m_per_px / dt_s, dtype=float),
        vz_m_s=np.asarray(-fld.v_px[keep] * m_per_px / dt_s, dtype=float),
        valid=np.asarray(valid, dtype=bool),
        s2n=np.asarray(fld.s2n[keep], dtype=float),
        n_rejected=int((~valid).sum()),
        n_total=int(valid.size),
    )


def _kwargs(theta, rotation, H_px, **extra):
    return dict(
        drum=DRUM, theta_rad=theta, rotation=rotation, c_m=(R_PX - H_px) * M_PER_PX,
        d_m=D_PX * M_PER_PX, dt_s=1.0, slice_width_m=6 * D_PX * M_PER_PX, **extra,
    )


def _shear(seed, rotation="cw", H_px=0.9 * R_PX, theta_deg=30.0):
    theta = np.deg2rad(theta_deg)
    a, b = sheared_drum_pair(
        drum=DRUM, theta_rad=theta, rotation=rotation, H_px=H_px, d_px=D_PX,
        profile=lambda z: shear_profile_px(z, H_px), seed=seed,
    )
    return a, b, theta


def _equal(f, g):
    for k in FIELDS:
        np.testing.assert_array_equal(getattr(f, k), getattr(g, k), err_msg=k)


@pytest.mark.parametrize(
    "case", ["cw", "ccw", "H_sigma", "excluded", "float", "cut_by_frame", "large_grains"]
)
def test_measure_slice_is_measure_strip_of_extract_strip_and_the_old_path(case):
    rotation = "ccw" if case == "ccw" else "cw"
    H_px = 0.9 * R_PX
    a, b, theta = _shear(3, rotation, H_px, 10.0 if case == "cut_by_frame" else 30.0)
    kw = _kwargs(theta, rotation, H_px)
    if case == "H_sigma":
        kw["H_sigma_m"] = (H_px - 7.0) * M_PER_PX
    if case == "excluded":
        ex = np.zeros(a.shape, bool)
        ex[200:240, 230:280] = True
        kw["excluded"] = ex
    if case == "float":
        a, b = a.astype(np.float64) * 3.1, b.astype(np.float64) * 3.1
    if case == "cut_by_frame":
        a, b = a[:420], b[:420]
    if case == "large_grains":  # the strip at 28 px per grain (area presampling)
        a, b = (cv2.resize(x, None, fx=2.0, fy=2.0, interpolation=cv2.INTER_CUBIC) for x in (a, b))
        kw["drum"] = DrumFrame((480.5, 480.5), 2 * R_PX, M_PER_PX / 2)
    old = _old_measure_slice(a, b, **kw)
    strip = piv.extract_strip(a, b, **kw)
    # uint8 frames give uint8 strips, unless area-averaged first (float32)
    assert strip.a.dtype == (np.float32 if case in ("float", "large_grains") else np.uint8)
    new = piv.measure_strip(pickle.loads(pickle.dumps(strip)))  # shipped to a worker
    _equal(old, new)
    _equal(old, piv.measure_slice(a, b, **kw))
    assert old.n_total > 20


def test_strip_pair_is_small_at_720p():
    from drumpiv.synthetic.synth import SynthParams, iter_synth_frames, synth_truth

    p = SynthParams(n_frames=2, seed=4)
    fa, fb = iter_synth_frames(p)
    t = synth_truth(p)
    drum = DrumFrame(tuple(t["center_px"]), t["radius_px"], t["m_per_px"])
    strip = piv.extract_strip(
        fa, fb, drum=drum, theta_rad=p.theta_rad, rotation=p.rotation, c_m=p.c_m, d_m=p.d_m,
        dt_s=1 / p.fps, slice_width_m=6 * p.d_m,
    )
    assert strip.a.dtype == np.uint8 and strip.mask.dtype == np.uint8
    assert len(pickle.dumps(strip)) < 400_000  # ~2 x 100 KB of strips, and the mask
    assert piv.measure_strip(strip).n_total > 50


def test_extract_strip_refuses_the_image_frame_and_bad_input():
    a, b, theta = _shear(0)
    kw = _kwargs(theta, "cw", 0.9 * R_PX)
    with pytest.raises(InputError):
        piv.extract_strip(a, b, **kw, settings=piv.PIVSettings(surface_frame=False))
    with pytest.raises(InputError):
        piv.extract_strip(a, b[:50], **kw)
    with pytest.raises(InputError):
        piv.extract_strip(a, b, **{**kw, "dt_s": 0.0})


def test_a_predictor_replaces_the_first_pass_and_keeps_the_profile(monkeypatch):
    H_px = 0.9 * R_PX
    a, b, theta = _shear(1, "cw", H_px)
    strip = piv.extract_strip(a, b, **_kwargs(theta, "cw", H_px))
    own = piv.measure_strip(strip)
    z = np.linspace(0.0, H_px, 40)
    # a rough guess: the true profile 1 px/pair off (the residual search is +-4 px)
    guess = piv.SlicePredictor(z * M_PER_PX, (shear_profile_px(z, H_px) + 1.0) * M_PER_PX)
    calls = []
    monkeypatch.setattr(piv, "_binned_first_pass", lambda *a, **k: calls.append(1))
    f = piv.measure_strip(strip, guess)
    assert not calls  # no first pass
    assert f.n_total == own.n_total
    assert f.valid.mean() > 0.9
    err = (f.vx_m_s / M_PER_PX - shear_profile_px(f.z_m / M_PER_PX, H_px))[f.valid]
    err_own = (own.vx_m_s / M_PER_PX - shear_profile_px(own.z_m / M_PER_PX, H_px))[own.valid]
    assert np.sqrt(np.mean(err**2)) < max(0.1, 1.5 * np.sqrt(np.mean(err_own**2)))
    with pytest.raises(InputError):
        piv.measure_strip(strip, piv.SlicePredictor(np.array([0.0]), np.array([np.nan])))


def test_the_predictors_v_z_is_the_drums_rigid_rotation():
    """v_z = -Omega x_s in Sigma for either sense (what SlicePredictor.vz_per_xs_1_s says)."""
    from drumpiv.synthetic.synth import SynthParams, iter_synth_frames, synth_truth

    for rotation in ("cw", "ccw"):
        p = SynthParams(width_px=640, height_px=480, n_frames=3, seed=2, rotation=rotation)
        frames = list(iter_synth_frames(p))
        t = synth_truth(p)
        drum = DrumFrame(tuple(t["center_px"]), t["radius_px"], t["m_per_px"])
        xs, vz = [], []
        for fa, fb in zip(frames[:-1], frames[1:], strict=True):
            f = piv.measure_slice(
                fa, fb, drum=drum, theta_rad=p.theta_rad, rotation=rotation, c_m=p.c_m,
                d_m=p.d_m, dt_s=1 / p.fps, slice_width_m=6 * p.d_m,
            )
            deep = f.valid & (f.z_m < 0.6 * p.H_m)
            xs.append(f.x_s_m[deep])
            vz.append(f.vz_m_s[deep])
        slope = np.polyfit(np.concatenate(xs), np.concatenate(vz), 1)[0]
        assert slope == pytest.approx(-t["omega_rad_s"], rel=0.3), rotation


def _sweep_rounding(f, sweeps):
    """How far two correct implementations of ``sweeps`` local-mean sweeps over ``f`` may differ.

    Each sweep sets a value to the mean of at most 9 finite neighbours, all bounded by
    ``M = max|f|`` (a mean never leaves that bound). Summed in another order (numpy's reductions
    take SIMD paths that depend on the CPU and on the array's layout), the sum of n <= 9 terms
    may differ from the exact one by (n - 1) eps sum|x_i| <= 8 n eps M, so the mean by
    8 eps M, plus half an ulp for the division: under 9 eps M per sweep. A mean is a contraction
    (the error of a mean is at most the largest error of its terms), so the errors of
    successive sweeps add: 9 eps M per sweep, for each of the two implementations.
    """
    finite = np.abs(f[np.isfinite(f)])
    return 2 * 9 * sweeps * np.finfo(float).eps * (finite.max() if finite.size else 0.0)


def test_the_stacked_outlier_replacement_equals_openpivs():
    """The same operations as OpenPIV's ``replace_outliers``, up to the rounding of sums taken
    in another order (not bit for bit: that depends on the CPU's SIMD, see ``_sweep_rounding``;
    a wrong neighbour or weight would be off by ~0.1 here, 1e12 times the tolerance)."""
    from openpiv import filters

    rng = np.random.default_rng(0)
    for trial in range(60):
        ny, nx = rng.integers(2, 30), rng.integers(1, 6)
        u, v = rng.normal(size=(2, ny, nx))
        flags = rng.random((ny, nx)) < rng.random() * 0.6
        if trial % 3 == 0:
            u[rng.random((ny, nx)) < 0.1] = np.nan
        for it in (1, 4, 10):
            ru, rv = filters.replace_outliers(
                u, v, flags, method="localmean", max_iter=it, kernel_size=1
            )
            mu, mv = piv._replace_localmean(np.stack([u, v]), flags, it)
            for ref, mine, comp in ((ru, mu, u), (rv, mv, v)):
                # NaN where OpenPIV leaves NaN (assert_allclose checks the positions)
                np.testing.assert_allclose(mine, np.asarray(ref), rtol=0,
                                           atol=_sweep_rounding(comp, it))


@pytest.mark.parametrize(
    "windows", [((33, 70), (17, 35)), ((17, 63), (9, 31)), ((16, 32), (8, 16))]
)
def test_the_binned_first_pass_takes_any_window_size(windows):
    """Odd sizes and steps (tops of both parities), and windows too small to bin (full res)."""
    H_px = 0.9 * R_PX
    a, b, theta = _shear(2, "cw", H_px)
    ws, ov = windows
    st = piv.PIVSettings(window_sizes=(ws, (16, 64)), overlaps=(ov, (8, 0)))
    f = piv.measure_slice(a, b, **_kwargs(theta, "cw", H_px), settings=st)
    g = piv.measure_slice(
        a, b, **_kwargs(theta, "cw", H_px), settings=dataclasses.replace(st, first_pass_bin=1)
    )
    assert f.valid.mean() > 0.85
    both = f.valid & g.valid
    assert np.median(np.abs(f.vx_m_s - g.vx_m_s)[both]) / M_PER_PX < 0.02  # px/pair


@pytest.mark.parametrize("settings", [
    piv.PIVSettings(),  # 20 px grains: the first pass at full resolution, by FFT
    piv.PIVSettings(first_pass_bin=2),  # binned: no OpenPIV
    piv.PIVSettings(window_sizes=((17, 63), (9, 31)), overlaps=((8, 31), (4, 15)),
                    first_pass_bin=2),
    piv.PIVSettings(window_sizes=((12, 24), (8, 16)), overlaps=((6, 12), (4, 8)),
                    first_pass_bin=2),  # too small to bin: full resolution
    piv.PIVSettings(first_pass_bin=2, correlation="fft"),
    piv.PIVSettings(first_pass_correlation="same"),
], ids=["default", "binned", "binned-odd", "too-small-to-bin", "fft-later", "ncc-first"])
def test_uses_circular_fft_says_when_openpiv_correlates(settings, monkeypatch):
    """The pool's workers import OpenPIV's correlation (openpiv.pyprocess, with scipy.signal)
    only for the videos whose pass uses it: the prediction must never say no where it does."""
    calls = []
    real = piv._correlation.circular_correlation
    monkeypatch.setattr(piv._correlation, "circular_correlation",
                        lambda *a, **k: (calls.append(1), real(*a, **k))[1])
    H_px = 0.9 * R_PX
    a, b, theta = _shear(3, "cw", H_px)
    piv.measure_slice(a, b, **_kwargs(theta, "cw", H_px), settings=settings)
    assert bool(calls) == piv.uses_circular_fft(settings, DRUM, D_PX * M_PER_PX)
