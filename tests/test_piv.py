"""drumpiv.piv.strip: masked window-deformation PIV in the slice Sigma."""

from __future__ import annotations

import importlib.resources as ir
import json

import numpy as np
import pytest
from openpiv import tools, windef
from openpiv.settings import PIVSettings as OpenPIVSettings
from skimage.registration._masked_phase_cross_correlation import cross_correlate_masked

from drumpiv.camera.drum_frame import DrumFrame, drum_coordinates, surface_coordinates
from drumpiv.errors import InputError
from drumpiv.piv import strip as piv
from drumpiv.piv._correlation import masked_ncc, peak_subpixel
from drumpiv.piv._shear_pair import grain_texture, shear_profile_px, sheared_drum_pair

M_PER_PX = 1e-4
R_PX = 200.0
D_PX = 20.0
DRUM = DrumFrame((240.0, 240.0), R_PX, M_PER_PX)


# ------------------------------------------------------------------ building blocks


def test_masked_ncc_equals_skimage_cross_correlate_masked():
    rng = np.random.default_rng(0)
    img = rng.random((80, 80)).astype(np.float32)
    h, w = 16, 32
    a = img[20 : 20 + h, 20 : 20 + w]
    b = img[18 : 18 + h, 17 : 17 + w]  # the pattern moved by (+2, +3)
    ma = np.ones((h, w), bool)
    ma[:5] = False
    ma[:, -4:] = False
    mb = np.roll(ma, 1, axis=0)
    ry, rx = h - 2, w - 2
    mine = masked_ncc(a[None], b[None], ma[None], mb[None], max_shift=(ry, rx))[0]
    ref = cross_correlate_masked(a, b, ma, mb, mode="full", overlap_ratio=0.5)
    dys = np.arange(-ry - 1, ry + 2)
    dxs = np.arange(-rx - 1, rx + 2)
    ref = ref[(h - 1 - dys)[:, None], (w - 1 - dxs)[None, :]]  # skimage's shift sign is opposite
    both = (mine != 0) & (ref != 0)
    assert both.sum() > 100
    np.testing.assert_allclose(mine[both], ref[both], atol=1e-4)
    i, j = np.unravel_index(np.argmax(mine), mine.shape)
    assert (dys[i], dxs[j]) == (2, 3)


def test_small_ncc_fft_equals_full_size():
    rng = np.random.default_rng(1)
    a = rng.random((3, 16, 64))
    b = np.roll(a, 2, axis=2) + 0.1 * rng.random(a.shape)
    m = np.ones(a.shape, bool)
    m[:, :6] = False
    small = masked_ncc(a, b, m, m, max_shift=(4, 4))
    full = masked_ncc(a, b, m, m)
    cy, cx = full.shape[1] // 2, full.shape[2] // 2
    np.testing.assert_allclose(small, full[:, cy - 5 : cy + 6, cx - 5 : cx + 6], atol=1e-5)


@pytest.mark.parametrize("method", ["gaussian", "parabolic", "centroid"])
def test_peak_subpixel_on_a_gaussian_peak(method):
    yy, xx = np.mgrid[-8:9, -8:9]
    dy, dx = 0.3, -0.4
    corr = np.exp(-((yy - dy) ** 2 + (xx - dx) ** 2) / 4.0)[None]
    gy, gx, s2n = peak_subpixel(corr, (8, 8), radius=(6, 6), method=method)
    if method == "centroid":  # the 3-point centroid is known to pull towards the integer
        assert 0 < gy[0] < dy and dx < gx[0] < 0
    else:
        tol = {"gaussian": 1e-6, "parabolic": 0.1}[method]
        assert abs(gy[0] - dy) < tol and abs(gx[0] - dx) < tol
    assert s2n[0] > 1.0


def test_settings_validate_and_serialise():
    s = piv.PIVSettings(window_sizes=(64, 32), overlaps=(32, 16))
    assert s.window_sizes == ((64, 64), (32, 32))
    d = s.to_dict()
    json.dumps(d)
    assert d["backend_resolved"] in ("scipy", "rust")
    auto = piv.PIVSettings()
    assert auto.to_dict()["window_sizes"] is None
    assert auto.to_dict(grain_px=20.0)["window_sizes"] == [[32, 64], [16, 64]]
    json.dumps(auto.to_dict(grain_px=27.0))
    with pytest.raises(ValueError):
        piv.PIVSettings(window_sizes=(64, 32), overlaps=(32,))
    with pytest.raises(ValueError):
        piv.PIVSettings(window_sizes=(32,), overlaps=(32,))
    with pytest.raises(ValueError):
        piv.PIVSettings(correlation="psychic")


def test_strip_transform_agrees_with_geometry():
    theta = np.deg2rad(33.0)
    for rotation in ("cw", "ccw"):
        z_top, x0 = 250.0, 70.0
        M = piv.strip_transform(DRUM, theta, rotation, z_top, x0)
        cols = np.array([0.0, 10.0, 70.0, 139.0])
        rows = np.array([0.0, 5.0, 100.0, 249.0])
        x_img = M[0, 0] * cols + M[0, 1] * rows + M[0, 2]
        y_img = M[1, 0] * cols + M[1, 1] * rows + M[1, 2]
        # the same points through drumpiv.camera.rim
        X, Y = drum_coordinates(cols - x0, z_top - rows, theta, rotation, R_PX)
        x_ref, y_ref = DRUM.center_px[0] + X, DRUM.center_px[1] - Y
        np.testing.assert_allclose(x_img, x_ref, atol=1e-9)
        np.testing.assert_allclose(y_img, y_ref, atol=1e-9)


def test_piv_pair_recovers_a_uniform_subpixel_shift():
    import cv2

    rng = np.random.default_rng(2)
    tex = grain_texture((256, 256), 16.0, rng)
    shift = (2.3, -1.6)  # (dx, dy)
    M = np.array([[1.0, 0.0, shift[0]], [0.0, 1.0, shift[1]]])
    b = cv2.warpAffine(tex, M, (256, 256), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    f = piv.piv_pair(tex, b, settings=piv.PIVSettings(window_sizes=(64, 32), overlaps=(32, 16)))
    inner = f.valid.copy()
    inner[:2], inner[-2:], inner[:, :2], inner[:, -2:] = False, False, False, False
    assert inner.sum() > 50
    # 2 % of the shift: what is left of linear-interpolation deformation bias (docs/piv.md)
    assert abs(np.median(f.u_px[inner]) - shift[0]) < 0.06
    assert abs(np.median(f.v_px[inner]) - shift[1]) < 0.06


# ------------------------------------------------------------------ OpenPIV's own example


def _openpiv_test1():
    d = ir.files("openpiv") / "data" / "test1"
    return tools.imread(d / "exp1_001_a.bmp"), tools.imread(d / "exp1_001_b.bmp")


def test_openpiv_test1_agrees_with_windef(capsys):
    a, b = _openpiv_test1()
    ref = OpenPIVSettings()
    ref.windowsizes, ref.overlap, ref.num_iterations = (64, 32, 16), (32, 16, 8), 3
    ref.normalized_correlation = True
    x, y, u, v, flags = windef.simple_multipass(a.astype(float), b.astype(float), ref)
    v = -v  # windef returns y up; back to the image frame
    ours = piv.piv_pair(
        a, b, settings=piv.PIVSettings(window_sizes=(64, 32, 16), overlaps=(32, 16, 8))
    )
    assert ours.u_px.shape == u.shape
    # same grid: OpenPIV puts a window's centre at top + size/2, drumpiv at the pixel-centre mean
    np.testing.assert_allclose(ours.x_px + 0.5, x)
    both = ours.valid & ~np.asarray(flags, dtype=bool)
    assert both.mean() > 0.7
    diff = np.hypot(ours.u_px - u, ours.v_px - v)[both]
    assert np.median(diff) < 0.1  # px, on displacements of ~0.5-2 px
    assert np.percentile(diff, 95) < 0.3


# ------------------------------------------------------------------ the slice Sigma


def _pairs(rotation, H_px, n, profile, theta_deg=30.0):
    theta = np.deg2rad(theta_deg)
    return [
        sheared_drum_pair(
            drum=DRUM,
            theta_rad=theta,
            rotation=rotation,
            H_px=H_px,
            d_px=D_PX,
            profile=profile,
            seed=s,
        )
        for s in range(n)
    ], theta


def _binned(z_px, v_px, H_px, bin_px):
    edges = np.arange(0.0, H_px + 1e-9, bin_px)
    idx = np.digitize(z_px, edges) - 1
    nb = len(edges) - 1
    ok = (idx >= 0) & (idx < nb) & np.isfinite(v_px)
    s = np.bincount(idx[ok], v_px[ok], minlength=nb)
    c = np.bincount(idx[ok], minlength=nb)
    zc = np.bincount(idx[ok], z_px[ok], minlength=nb)
    with np.errstate(invalid="ignore"):
        return zc / c, s / c


def _slice_kwargs(theta, rotation, H_px):
    return dict(
        drum=DRUM,
        theta_rad=theta,
        rotation=rotation,
        c_m=(R_PX - H_px) * M_PER_PX,
        d_m=D_PX * M_PER_PX,
        dt_s=1.0,
        slice_width_m=6 * D_PX * M_PER_PX,
    )


def _naive_windef(a, b, theta, rotation, H_px):
    """The trap: zero-fill the empty drum and run openpiv.windef as is (its own static mask,
    as ``windef.process_image_pair`` does, minus the file I/O), then keep Sigma."""
    from drumpiv.camera.drum_frame import velocity_to_surface

    yy, xx = np.mgrid[0 : a.shape[0], 0 : a.shape[1]]
    X, Y = DRUM.to_drum(xx, yy)
    _, z = surface_coordinates(X / M_PER_PX, Y / M_PER_PX, theta, rotation, R_PX)
    bed = (X**2 + Y**2 <= (R_PX * M_PER_PX) ** 2) & (z <= H_px)
    s = OpenPIVSettings()
    s.windowsizes, s.overlap, s.num_iterations = (64, 32, 16), (32, 16, 8), 3
    x, y, u, v, grid_mask, flags = piv.windef_reference(a, b, s, mask=~bed)
    Xv, Yv = DRUM.to_drum(x, y)
    xs_v, z_v = surface_coordinates(Xv / M_PER_PX, Yv / M_PER_PX, theta, rotation, R_PX)
    vx, _ = velocity_to_surface(u, -v, theta, rotation)  # image v is down
    keep = (np.abs(xs_v) <= 3 * D_PX) & (z_v <= H_px) & (z_v >= 0) & ~grid_mask & ~flags
    return z_v[keep], vx[keep]


@pytest.mark.parametrize("rotation", ["cw", "ccw"])
def test_shear_profile_recovered_and_top_bins_unbiased(rotation, capsys):
    H_px = 0.9 * R_PX
    profile = lambda z: shear_profile_px(z, H_px)  # noqa: E731
    pairs, theta = _pairs(rotation, H_px, 5, profile)
    kw = _slice_kwargs(theta, rotation, H_px)
    z_all, v_all, zn_all, vn_all = [], [], [], []
    n_rej = n_tot = 0
    for a, b in pairs:
        f = piv.measure_slice(a, b, **kw)
        assert np.all(np.abs(f.x_s_m) <= 3 * D_PX * M_PER_PX + 1e-9)
        z_all.append(f.z_m[f.valid] / M_PER_PX)
        v_all.append(f.vx_m_s[f.valid] / M_PER_PX)
        assert np.sqrt(np.mean(f.vz_m_s[f.valid] ** 2)) / M_PER_PX < 0.15  # v_z ~ 0
        n_rej += f.n_rejected
        n_tot += f.n_total
    assert n_rej / n_tot < 0.1
    zc, vb = _binned(np.concatenate(z_all), np.concatenate(v_all), H_px, D_PX / 2)
    vmax = np.abs(profile(np.linspace(0, H_px, 200))).max()
    err = (vb - profile(zc)) / vmax
    sel = (zc > 0.05 * H_px) & (zc < 0.92 * H_px)
    assert np.all(np.isfinite(err[sel]))
    assert np.sqrt(np.mean(err[sel] ** 2)) < 0.05
    # the two top bins (the last grain diameter under the surface) are unbiased
    assert np.all(np.abs(err[-2:]) < 0.03), err[-2:]
    # ... where zero-filling the mask and running windef as is is not
    for a, b in pairs[:2]:
        zn, vn = _naive_windef(a, b, theta, rotation, H_px)
        zn_all.append(zn)
        vn_all.append(vn)
    zcn, vbn = _binned(np.concatenate(zn_all), np.concatenate(vn_all), H_px, D_PX / 2)
    err_naive = (vbn - profile(zcn)) / vmax
    assert np.nanmean(err_naive[-2:]) < -0.1, err_naive[-2:]


def test_image_frame_mode_gives_the_profile_too():
    H_px = 0.8 * R_PX
    profile = lambda z: shear_profile_px(z, H_px, u_top=4.0, lam=0.2)  # noqa: E731
    pairs, theta = _pairs("ccw", H_px, 2, profile)
    s = piv.PIVSettings(surface_frame=False, window_sizes=(64, 32), overlaps=(32, 16))
    zs, vs = [], []
    for a, b in pairs:
        f = piv.measure_slice(a, b, **_slice_kwargs(theta, "ccw", H_px), settings=s)
        zs.append(f.z_m[f.valid] / M_PER_PX)
        vs.append(f.vx_m_s[f.valid] / M_PER_PX)
    zc, vb = _binned(np.concatenate(zs), np.concatenate(vs), H_px, D_PX)
    sel = (zc > 0.05 * H_px) & (zc < 0.92 * H_px)
    err = (vb - profile(zc))[sel] / 4.0
    assert np.sqrt(np.nanmean(err**2)) < 0.05


def test_unrelated_frames_are_rejected_and_counted():
    rng = np.random.default_rng(5)
    H_px = 0.9 * R_PX
    a, _ = sheared_drum_pair(
        drum=DRUM,
        theta_rad=0.5,
        rotation="cw",
        H_px=H_px,
        d_px=D_PX,
        profile=lambda z: 0 * z,
        seed=1,
    )
    b = rng.integers(0, 255, a.shape).astype(np.uint8)
    f = piv.measure_slice(a, b, **_slice_kwargs(0.5, "cw", H_px))
    assert f.n_total > 30
    assert f.rejected_fraction > 0.5


def test_bad_input_is_an_input_error():
    a = np.zeros((100, 100), np.uint8)
    kw = _slice_kwargs(0.5, "cw", 100.0)
    with pytest.raises(InputError):
        piv.measure_slice(a, a[:50], **kw)
    with pytest.raises(InputError):
        piv.measure_slice(a, a, **{**kw, "c_m": 2 * R_PX * M_PER_PX})
    with pytest.raises(InputError):
        piv.measure_slice(a, a, **{**kw, "dt_s": 0.0})


# ------------------------------------------------------------------ synth.py's moving grains


@pytest.mark.parametrize(("rotation", "h_over_r", "fps"), [("ccw", 1.0, 60.0), ("cw", 0.8, 30.0)])
def test_synth_video_profile_within_the_design_tolerance(rotation, h_over_r, fps):
    from drumpiv.piv.profile import ProfileAccumulator, bin_edges
    from drumpiv.synthetic.synth import SynthParams, iter_synth_frames, synth_truth

    p = SynthParams(
        width_px=640,
        height_px=480,
        fps=fps,
        n_frames=6,
        d_m=0.010,
        rotation=rotation,
        h_over_r=h_over_r,
        seed=3,
    )
    truth = synth_truth(p)
    drum = DrumFrame(tuple(truth["center_px"]), truth["radius_px"], truth["m_per_px"])
    acc = ProfileAccumulator(bin_edges(p.H_m, p.d_m, 0.5), 3 * p.d_m)
    frames = iter_synth_frames(p)
    a = next(frames)
    for b in frames:
        acc.add(
            piv.measure_slice(
                a,
                b,
                drum=drum,
                theta_rad=p.theta_rad,
                rotation=rotation,
                c_m=p.c_m,
                d_m=p.d_m,
                dt_s=1.0 / fps,
                slice_width_m=6 * p.d_m,
            )
        )
        a = b
    prof = acc.result()
    v_true = np.interp(prof.z_m, truth["profile_z_m"], truth["profile_vx_m_s"])
    vmax = np.max(np.abs(truth["profile_vx_m_s"]))
    sel = (prof.z_m >= 0.05 * p.H_m) & (prof.z_m <= 0.92 * p.H_m)
    err = (prof.vx_m_s - v_true)[sel] / vmax
    assert np.all(np.isfinite(err))
    assert np.sqrt(np.mean(err**2)) < 0.05
    assert prof.valid_fraction > 0.8
    assert np.nanmax(np.abs(prof.vz_m_s[sel])) / vmax < 0.03  # v_z averages to ~0 in Sigma


def test_a_drum_cut_by_the_frame_edge_only_uses_pixels_in_the_image():
    H_px = 0.9 * R_PX
    profile = lambda z: shear_profile_px(z, H_px)  # noqa: E731
    ((a, b),) = _pairs("ccw", H_px, 1, profile, theta_deg=10.0)[0]
    # crop the frame just under the drum's lowest point: the strip's foot leaves the image
    a, b = a[:420], b[:420]
    f = piv.measure_slice(a, b, **_slice_kwargs(np.deg2rad(10.0), "ccw", H_px))
    z = f.z_m / M_PER_PX
    # every vector's position (the centroid of its bed pixels) lies in the cropped image
    X, Y = drum_coordinates(f.x_s_m, f.z_m, np.deg2rad(10.0), "ccw", R_PX * M_PER_PX)
    _, y_img = DRUM.to_image(X, Y)
    assert y_img.max() <= 419.5
    assert z.min() > 5  # the lowest ~15 px of Sigma are outside the frame
    err = (f.vx_m_s / M_PER_PX - profile(z))[f.valid]
    assert np.sqrt(np.mean(err**2)) < 0.3


def test_median_test_catches_an_outlier_in_a_sheared_rotating_strip_field():
    rng = np.random.default_rng(7)
    z = np.arange(40.0)[:, None]
    x = np.array([-32.0, 32.0])[None, :]
    u = 6 * np.exp((z - 40) / 5.0) + 0 * x + rng.normal(0, 0.02, (40, 2))  # steep rows
    v = 0.007 * x + 0 * z + rng.normal(0, 0.02, (40, 2))  # rotation: v_z grows along a row
    u[20, 1] += 1.5
    s = piv.PIVSettings()
    in_bed = np.ones(u.shape, bool)
    flags = piv._validate(u, v, np.full(u.shape, 5.0), in_bed, 30.0, s, detrend_rows=True)
    assert flags[20, 1]
    assert flags.sum() <= 3  # the outlier (and at most its row partner and a neighbour)
    # without the detrending the steep top and the rotation fail many good vectors
    plain = piv._validate(u, v, np.full(u.shape, 5.0), in_bed, 30.0, s, detrend_rows=False)
    assert plain.sum() > flags.sum()
