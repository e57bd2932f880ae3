"""Ensemble correlation (drumpiv.piv.ensemble): truth drawn here, apart from the code under test."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from drumpiv.camera.drum_frame import DrumFrame, surface_coordinates
from drumpiv.errors import InputError
from drumpiv.piv import ensemble as E
from drumpiv.piv._shear_pair import grain_texture, shear_profile_px, sheared_drum_pair

R, D, M = 200.0, 20.0, 1e-4
DRUM = DrumFrame((240.0, 240.0), R, M)
THETA, ROT, H = np.deg2rad(30.0), "cw", 0.9 * R


def _pair(ux, uz, seed, noise=3.0, H_px=H):
    """Frames whose bed texture moves rigidly by ``(ux, uz)`` px along ``(e_x, e_z)``."""
    rng = np.random.default_rng(seed)
    margin = 40
    n = int(2 * R + 2 * margin)
    tex = grain_texture((n, n), D, rng)
    yy, xx = np.mgrid[0:480, 0:480].astype(np.float64)
    X, Y = xx - DRUM.center_px[0], DRUM.center_px[1] - yy
    xs, z = surface_coordinates(X, Y, THETA, ROT, R)
    inside = (X**2 + Y**2 <= R**2) & (z <= H_px)
    out = []
    for k in (0.0, 1.0):
        mx = (xs - k * ux + R + margin).astype(np.float32)
        my = (z - k * uz + margin).astype(np.float32)
        img = cv2.remap(tex, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
        img = np.where(inside, img, 12.0) + rng.normal(0, noise, img.shape)
        out.append(np.clip(img, 0, 255).astype(np.uint8))
    return out


def _multipass(geom, pairs, band, searches=None, step=1, H_px=H):
    pred = None
    for s in searches or (E.FIRST_PASS_SEARCH, (4, 4), (4, 4)):
        acc = E.EnsembleAccumulator(geom, predictor=pred, search_px=s)
        for a, b in pairs:
            acc.add_frames(a, b, THETA, ROT, H_px * M)
        f = E.ensemble_result(acc, band_px=band, dt_s=1.0, step_px=step)
        pred = f.predictor()
    return f, acc


@pytest.fixture(scope="module")
def geom():
    return E.ensemble_strip_geometry(DRUM, D * M, 6 * D * M, H * M)


@pytest.fixture(scope="module")
def uniform_pairs():
    return [_pair(2.3, 0.4, seed=s) for s in range(10)]


def test_uniform_shift_recovered_better_than_single_pairs(geom, uniform_pairs):
    f, _ = _multipass(geom, uniform_pairs, band=20, step=20)
    ok = f.valid & (f.z_px > 0.15 * H) & (f.z_px < 0.85 * H)
    assert ok.sum() >= 4
    assert np.all(np.abs(f.u_px[ok] - 2.3) <= 0.02), f.u_px[ok]
    assert np.all(np.abs(f.v_px[ok] + 0.4) <= 0.02), f.v_px[ok]  # v along rows = -z
    assert np.allclose(f.vz_m_s[ok], 0.4 * M, atol=0.02 * M)
    # the same bands from single pairs scatter more
    single = []
    for a, b in uniform_pairs[:4]:
        g, _ = _multipass(geom, [(a, b)], band=20, step=20)
        single.append(g.u_px[ok])
    single_err = np.abs(np.array(single) - 2.3)
    assert np.nanmax(single_err) > np.abs(f.u_px[ok] - 2.3).max()


def test_shear_top_bands_within_5_percent(geom):
    """0.1 d bands on the shear field (u = 6 px at the surface, steepest there)."""
    prof = lambda z: shear_profile_px(z, H)  # noqa: E731
    pairs = [
        sheared_drum_pair(drum=DRUM, theta_rad=THETA, rotation=ROT, H_px=H, d_px=D,
                          profile=prof, seed=s)
        for s in range(5)
    ]
    f, _ = _multipass(geom, pairs, band=2, searches=(E.FIRST_PASS_SEARCH, (4, 4), (4, 4), (4, 4)))
    ok = f.valid
    err = (f.u_px[ok] - prof(f.z_px[ok])) / 6.0
    z = f.z_px[ok]
    mid = (z > 0.05 * H) & (z < 0.92 * H)
    top = z >= 0.92 * H
    assert top.sum() >= 10
    assert np.sqrt(np.mean(err[mid] ** 2)) < 0.01
    assert np.abs(err[top]).max() < 0.05, err[top]


@pytest.mark.parametrize("sigma", [0.3, 0.6, 1.0])
def test_fluctuations_from_the_peak_widths(geom, sigma):
    """Rigid per-pair displacements (2.3, 0.4) + N(0, sigma) per axis: the RMS within 15 %
    of the drawn displacements' std."""
    rng = np.random.default_rng(7)
    du = 2.3 + rng.normal(0, sigma, 40)
    dz = 0.4 + rng.normal(0, sigma, 40)
    pairs = [_pair(x, y, seed=100 + i) for i, (x, y) in enumerate(zip(du, dz, strict=True))]
    f, _ = _multipass(geom, pairs, band=40, step=20)
    ok = f.valid & (f.z_px > 0.15 * H) & (f.z_px < 0.85 * H)
    assert ok.sum() >= 4
    ur, vr = np.median(f.u_rms_px[ok]), np.median(f.v_rms_px[ok])
    assert abs(ur / du.std() - 1) < 0.15, (ur, du.std())
    assert abs(vr / dz.std() - 1) < 0.15, (vr, dz.std())


def test_band_cut_by_the_surface_has_no_bias(geom, uniform_pairs):
    f, acc = _multipass(geom, uniform_pairs, band=10, step=1)
    # bands whose rows straddle the top of the mask (about half their rows in the bed)
    top_row = np.flatnonzero(acc.n_valid > 0)[0]
    cut = f.valid & (np.abs(f.row_centre - top_row) < 3)
    assert cut.sum() >= 2
    assert np.all(np.abs(f.u_px[cut] - 2.3) <= 0.05), f.u_px[cut]
    assert np.all(np.abs(f.v_px[cut] + 0.4) <= 0.05), f.v_px[cut]


def test_merge_in_chunks_equals_one_accumulator(geom, uniform_pairs):
    strips = [
        E.extract_ensemble_strips(a, b, geom, THETA, ROT, H * M) for a, b in uniform_pairs[:5]
    ]
    one = E.EnsembleAccumulator(geom, search_px=(4, 6))
    for s in strips:
        one.add(*s)
    c1 = E.EnsembleAccumulator(geom, search_px=(4, 6))
    c2 = E.EnsembleAccumulator(geom, search_px=(4, 6))
    c3 = E.EnsembleAccumulator(geom, search_px=(4, 6))
    for s in strips[:2]:
        c1.add(*s)
    c2.add(*strips[2])
    for s in strips[3:]:
        c3.add(*s)
    merged = c1.copy().merge(c2).merge(c3)
    for nm in ("X", "Y", "K", "Da", "Db", "KA", "DA", "DF", "n_valid"):
        a, b = getattr(one, nm), getattr(merged, nm)
        assert np.allclose(a, b, rtol=1e-12, atol=1e-9 * np.abs(a).max()), nm
    assert merged.n_pairs == 5
    fa = E.ensemble_result(one, 20, 1.0, step_px=20, fluctuations=False)
    fb = E.ensemble_result(merged, 20, 1.0, step_px=20, fluctuations=False)
    assert np.allclose(fa.u_px, fb.u_px, atol=1e-9, equal_nan=True)
    with pytest.raises(InputError):
        one.merge(E.EnsembleAccumulator(geom, search_px=(4, 4)))


def test_memory_does_not_grow_with_pairs(geom, uniform_pairs):
    acc = E.EnsembleAccumulator(geom)
    acc.add_frames(*uniform_pairs[0], THETA, ROT, H * M)
    n1 = acc.nbytes()
    for a, b in uniform_pairs[1:]:
        acc.add_frames(a, b, THETA, ROT, H * M)
    assert acc.nbytes() == n1 and acc.n_pairs == len(uniform_pairs)


def test_general_mask_path_equals_the_interval_path(geom, uniform_pairs, monkeypatch):
    a, b = uniform_pairs[0]
    sa, sb, ma, mb = E.extract_ensemble_strips(a, b, geom, THETA, ROT, H * M)
    acc = E.EnsembleAccumulator(geom)
    pa = E._highpass(sa, ma, 21) * acc._sigma_cols
    pb = E._highpass(sb, mb, 21)
    ms = ma & acc._sigma_cols
    rows = np.arange(15, geom.n_rows - 15)
    fast = acc._norm_terms(pa, ms, pb, mb, rows)
    orig = E._row_intervals
    monkeypatch.setattr(E, "_row_intervals", lambda m: orig(m)[:2] + (False,))
    slow = acc._norm_terms(pa, ms, pb, mb, rows)
    for x, y in zip(fast, slow, strict=True):
        assert np.allclose(x, y, rtol=1e-6, atol=1e-6 * np.abs(x).max())


def test_user_mask_excludes_pixels_and_keeps_the_shift(geom, uniform_pairs):
    ex = np.zeros(uniform_pairs[0][0].shape, np.uint8)
    cv2.circle(ex, (240, 330), 30, 1, -1)
    ex = ex.astype(bool)
    pred = None
    for s in (E.FIRST_PASS_SEARCH, (4, 4)):
        acc = E.EnsembleAccumulator(geom, predictor=pred, search_px=s)
        for a, b in uniform_pairs[:5]:
            acc.add_frames(a, b, THETA, ROT, H * M, excluded=ex)
        f = E.ensemble_result(acc, 20, 1.0, step_px=20, fluctuations=False)
        pred = f.predictor()
    ok = f.valid & (f.z_px > 0.1 * H) & (f.z_px < 0.85 * H)
    assert np.all(np.abs(f.u_px[ok] - 2.3) <= 0.03), f.u_px[ok]


def test_bad_input_raises(geom, uniform_pairs):
    a, b = uniform_pairs[0]
    with pytest.raises(InputError):
        E.extract_ensemble_strips(a, b[:100], geom, THETA, ROT, H * M)
    with pytest.raises(InputError):
        E.extract_ensemble_strips(a, b, geom, THETA, ROT, 2 * H * M)  # above H_max
    acc = E.EnsembleAccumulator(geom)
    sa, sb, ma, mb = E.extract_ensemble_strips(a, b, geom, THETA, ROT, H * M)
    with pytest.raises(InputError):
        acc.add(sa[:-1], sb, ma, mb)
    with pytest.raises(InputError):
        acc.add(sa, sb, np.zeros_like(ma), mb)
    with pytest.raises(InputError):
        E.ensemble_result(acc, 2, 1.0)  # no pair
    with pytest.raises(InputError):
        E.EnsembleAccumulator(geom, search_px=(4, 200))
    with pytest.raises(InputError):
        E.EnsembleAccumulator(geom, predictor=E.RowPredictor(np.zeros(3), np.zeros(3)))


def test_to_profile_bins(geom, uniform_pairs):
    from drumpiv.piv.profile import bin_edges

    f, _ = _multipass(geom, uniform_pairs[:4], band=2, step=1)
    e = bin_edges(H * M, D * M)
    p = E.to_profile(f, e)
    sel = (p.z_m > 0.1 * H * M) & (p.z_m < 0.9 * H * M)
    assert np.allclose(p.vx_m_s[sel], 2.3 * M, atol=0.03 * M)
    assert p.n_pairs == 4 and len(p.z_m) == len(e) - 1
    rows = f.per_z()
    assert np.all(np.diff(rows["z_m"]) >= 0)


def test_kernels_equal_the_numpy_sums(geom, uniform_pairs):
    """One pair's sums (numba kernels) against numpy: the direct correlation over Sigma at each
    (dy, dx) and Padfield's terms from the prefix-sum formulas, to 1e-9 relative."""
    a, b = uniform_pairs[0]
    sa, sb, ma, mb = E.extract_ensemble_strips(a, b, geom, THETA, ROT, H * M)
    acc = E.EnsembleAccumulator(geom, search_px=(3, 5)).add(sa, sb, ma, mb)
    k = acc.highpass_px
    # the high-pass against its cv2 form (float32 box filter)
    pa_full = E._highpass(sa, ma, k).astype(np.float64)
    pb = E._highpass(sb, mb, k).astype(np.float64)
    n, w = sa.shape
    pf_nb = np.empty((n, w))
    c = np.zeros((2, n, w + 1))
    lo, hi = np.empty(n, np.int64), np.empty(n, np.int64)
    assert E._highpass_rows(np.ascontiguousarray(sa), ma, k, pf_nb, c[0], c[1], lo, hi)
    assert np.allclose(pf_nb, pa_full, atol=1e-4 * np.abs(pa_full).max())
    pbn = np.empty((n, w))
    E._highpass_rows(np.ascontiguousarray(sb), mb, k, pbn, c[0], c[1], lo, hi)
    assert np.allclose(pbn, pb, atol=1e-4 * np.abs(pb).max())
    ms = ma & acc._sigma_cols
    pa = pf_nb * acc._sigma_cols
    rows = np.flatnonzero(ms.any(axis=1))
    K, Da, Db = acc._norm_terms(pa, ms, pbn, mb, rows)
    for x, y in ((acc.K[rows], K), (acc.Da[rows], Da), (acc.Db[rows], Db)):
        assert np.allclose(x, y, rtol=1e-9, atol=1e-9 * np.abs(y).max())
    ref = np.zeros((len(rows), 7, 11))
    for q, r in enumerate(rows):
        for iy, dy in enumerate(range(-3, 4)):
            for ix, dx in enumerate(range(-5, 6)):
                ref[q, iy, ix] = np.dot(pa[r], np.roll(pbn[r + dy], -dx))
    assert np.allclose(acc.X[rows], ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=(
    "ensemble RMS and pair-mode std measure different spreads on synth videos: rigid grains "
    "move with their centres, so a strip row carries displacements v(z +- d/2) (ensemble: "
    "texture spread, ~|dv/dz| d/sqrt(12)), while a window's vector averages them (pair std: "
    "window-to-window variation + the bin's gradient); ratio 0.4-1.5 where the pairs resolve"))
def test_fluctuations_against_pair_std_on_a_synth_video(tmp_path):
    """720p synth video (2 s, seed 4): ensemble v_x RMS per 0.5 d bin within 15 % of the pair
    mode's vx_std_m_s where the pairs resolve it (pair std >= 3x its noise floor, the median
    pair std of the bins below 0.6 H, where the synth flow has no spread but the noise)."""
    from drumpiv.piv.profile import ProfileAccumulator, bin_edges
    from drumpiv.piv.strip import measure_slice
    from drumpiv.surface.detect import detect_surface
    from drumpiv.synthetic.synth import SynthParams, write_synth_video

    p = SynthParams(duration_s=2, seed=4)
    path = tmp_path / "s.mp4"
    t = write_synth_video(path, p)
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY))
    drum = DrumFrame(tuple(t["center_px"]), t["radius_px"], t["m_per_px"])
    dt = 1 / p.fps
    surf = [detect_surface(f, drum, grain_diameter_m=p.d_m) for f in frames]
    H_m = drum.radius_m - np.nanmedian([s.c_m for s in surf])
    e, w = bin_edges(H_m, p.d_m), 6 * p.d_m
    pacc = ProfileAccumulator(e, 0.5 * w)
    pairs = []
    for i in range(len(frames) - 1):
        sa, sb = surf[i], surf[i + 1]
        if not (sa.ok and sb.ok):
            continue
        th, c = 0.5 * (sa.theta_rad + sb.theta_rad), 0.5 * (sa.c_m + sb.c_m)
        pairs.append((i, th, sa.H_sigma_m, sb.H_sigma_m))
        pacc.add(measure_slice(frames[i], frames[i + 1], drum=drum, theta_rad=th,
                               rotation=p.rotation, c_m=c, d_m=p.d_m, dt_s=dt, slice_width_m=w,
                               H_sigma_m=0.5 * (sa.H_sigma_m + sb.H_sigma_m)))
    pp = pacc.result()
    geom = E.ensemble_strip_geometry(drum, p.d_m, w, max(max(q[2:]) for q in pairs) + 0.5 * p.d_m)
    pred = None
    for k, s in enumerate((E.FIRST_PASS_SEARCH, (4, 4), (4, 4))):
        acc = E.EnsembleAccumulator(geom, predictor=pred, search_px=s, auto=(k == 2))
        for i, th, ha, hb in pairs:
            acc.add_frames(frames[i], frames[i + 1], th, p.rotation, (ha, hb))
        f = E.ensemble_result(acc, max(1, round(0.1 * geom.d_px)), dt, fluctuations=(k == 2))
        pred = f.predictor()
    ep = E.to_profile(f, e)
    zc = pp.z_m / H_m
    floor = np.nanmedian(pp.vx_std_m_s[zc < 0.6])
    res = np.isfinite(pp.vx_std_m_s) & (pp.vx_std_m_s >= 3 * floor)
    assert res.sum() >= 4
    ratio = ep.vx_std_m_s[res] / pp.vx_std_m_s[res]
    assert np.all(np.abs(ratio - 1) <= 0.15), ratio


def test_fit_geometry_widens_the_margins_and_keeps_the_grid(geom, uniform_pairs):
    """A predictor faster than the grid's margins (issue #21: a pass 2 finding the top bands
    beyond pass 1's search) gets a wider grid whose rows keep their z and columns their x_s."""
    assert E.fit_geometry(geom, None, (4, 4)) == (geom, None)
    u = np.full(geom.n_rows, float(geom.margin_px - 2))
    v = np.linspace(-5.0, 5.0, geom.n_rows)
    pred = E.RowPredictor(u, v)
    with pytest.raises(InputError, match="fit_geometry"):
        E.EnsembleAccumulator(geom, pred, (4, 4))
    g2, p2 = E.fit_geometry(geom, pred, (4, 4))
    assert g2.margin_px >= geom.margin_px + 3 and g2.row_pad_px >= 10
    E.EnsembleAccumulator(g2, p2, (4, 4))  # accepted
    dr = g2.row_pad_px - geom.row_pad_px
    dc = g2.margin_px - geom.margin_px
    np.testing.assert_array_equal(g2.z_px[dr : dr + geom.n_rows], geom.z_px)
    np.testing.assert_array_equal(g2.x_s_px[dc : dc + geom.n_cols], geom.x_s_px)
    np.testing.assert_allclose(p2.v_px[dr : dr + geom.n_rows], v)
    assert np.all(p2.v_px[:dr] == v[0]) and np.all(p2.v_px[dr + geom.n_rows :] == v[-1])
    # frame A's strip is the same image on the same (z, x_s)
    a, b = uniform_pairs[0]
    s1, _, m1, _ = E.extract_ensemble_strips(a, b, geom, THETA, ROT, H * M)
    s2, _, m2, _ = E.extract_ensemble_strips(a, b, g2, THETA, ROT, H * M)
    np.testing.assert_array_equal(s2[dr : dr + geom.n_rows, dc : dc + geom.n_cols], s1)
    np.testing.assert_array_equal(m2[dr : dr + geom.n_rows, dc : dc + geom.n_cols], m1)


def test_rms_above_one_px_is_censored_then_measured_with_a_plan(geom):
    """Per-pair displacements with sigma_u = 1.8 px: the default last pass (+-4 px, 2 kernel
    factors, variance bound 1 px^2) flags the bands as censored (NaN, not 1 px); the search
    final_pass_plan chooses from them measures sigma_u within 15 %."""
    rng = np.random.default_rng(11)
    du = 2.3 + rng.normal(0, 1.8, 40)
    dz = 0.4 + rng.normal(0, 0.3, 40)
    pairs = [_pair(x, y, seed=300 + i) for i, (x, y) in enumerate(zip(du, dz, strict=True))]
    f, _ = _multipass(geom, pairs, band=40, step=20)
    ok = f.valid & (f.z_px > 0.15 * H) & (f.z_px < 0.85 * H)
    assert ok.sum() >= 4
    assert f.u_rms_censored[ok].all() and np.isnan(f.u_rms_px[ok]).all()
    assert not f.v_rms_censored[ok].any()
    prof = E.to_profile(f, np.linspace(0.2 * H * M, 0.8 * H * M, 4))
    assert np.isnan(prof.vx_std_m_s).all() and np.isfinite(prof.vz_std_m_s).all()
    assert prof.attrs["vx_rms_censored_bins"] == 3
    assert np.isfinite(prof.vx_m_s).all()  # the mean is measured
    plan = E.final_pass_plan(f, geom.d_px)
    assert plan["censored"][1] > 0 and plan["search_px"][0] == 4  # v: the default
    pred, g = f.predictor(), geom
    for _ in range(3):  # as analyze: widen while the fit sits at its bound
        g, p = E.fit_geometry(g, pred, plan["search_px"])
        acc = E.EnsembleAccumulator(g, predictor=p, search_px=plan["search_px"])
        for a, b in pairs:
            acc.add_frames(a, b, THETA, ROT, H * M)
        f2 = E.ensemble_result(acc, 40, 1.0, step_px=20, rms_taps=plan["rms_taps"])
        nxt = E.final_pass_plan(f2, g.d_px)
        if not any(nxt["censored"]):
            break
        plan, pred = nxt, f2.predictor()
    ok2 = f2.valid & (f2.z_px > 0.15 * H) & (f2.z_px < 0.85 * H)
    assert ok2.sum() >= 4 and not f2.u_rms_censored[ok2].any()
    ur, vr = np.median(f2.u_rms_px[ok2]), np.median(f2.v_rms_px[ok2])
    assert abs(ur / du.std() - 1) < 0.15, (ur, du.std(), plan)
    assert abs(vr / dz.std() - 1) < 0.15, (vr, dz.std())
    # the wider search leaves the mean where the default one found it
    m1 = np.median(f.u_px[ok])
    assert abs(np.median(f2.u_px[ok2]) - m1) < 0.02
