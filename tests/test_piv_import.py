"""PIV vector files (PIVlab, DaVis, OpenPIV, Insight) via pivpy into drumpiv's Sigma and profile.

pivpy's bundled example files check the reading and the units; a drum flow made from the model
and written as an OpenPIV text file checks the geometry (surface frame, Sigma, H, theta) and the
whole import down to the profile and a batch.
"""

from __future__ import annotations

import math
from importlib import resources

import numpy as np
import pandas as pd
import pytest

from drumpiv.errors import InputError
from drumpiv.model.equations import drum_velocity, velocity_profile
from drumpiv.pipeline import vectors as P

DATA = resources.files("pivpy") / "data"


@pytest.mark.parametrize("rel, n_t", [
    ("openpiv_txt/exp1_001_b.txt", 1),
    ("openpiv_vec/exp1_001_b.vec", 1),
    ("Insight/Run000001.T000.D000.P000.H001.L.vec", 1),
    ("PIV_Challenge/B00001.txt", 1),
])
def test_pivpy_example_files_are_read(rel, n_t):
    path = DATA / rel
    assert P.is_vector_source(path)
    ds = P.read_vector_fields(path)
    assert ds.sizes["t"] == n_t and ds.sizes["x"] > 3 and ds.sizes["y"] > 3
    assert np.isfinite(ds["u"].values).any()


def test_units_come_from_the_header_when_it_states_them():
    # Insight: VARIABLES="X mm", "Y mm", "U m/s" (pivpy labels them "pix" and "mm")
    assert P.header_units(DATA / "Insight/Run000001.T000.D000.P000.H001.L.vec") == ("mm", "m/s")
    assert P.header_units(DATA / "PIV_Challenge/B00001.txt") == ("mm", "m/s")  # DaVis 8
    assert P.header_units(DATA / "openpiv_txt/exp1_001_b.txt") == (None, None)


def test_conversion_to_si_of_a_calibrated_insight_file():
    path = DATA / "Insight/Run000001.T000.D000.P000.H001.L.vec"
    ds = P.read_vector_fields(path)
    opts = P.ImportOptions(center=(10.0, -10.0), radius=5.0, y_axis="up")
    X, Y, vX, vY, valid, R_m, info = P.to_si(ds, opts)
    assert info == {"position_unit": "mm", "velocity_unit": "m/s", "m_per_unit": 1e-3}
    assert R_m == pytest.approx(5e-3)
    assert np.nanmax(np.hypot(X, Y)[valid[0]]) < R_m
    u = np.asarray(ds.transpose("t", "y", "x")["u"])
    np.testing.assert_allclose(vX, u)  # m/s already
    # the CHC flag (-1 masked) is honoured
    chc = np.asarray(ds.transpose("t", "y", "x")["chc"])
    assert not valid[chc <= 0].any()


def test_pixel_units_need_a_scale_and_a_time():
    ds = P.read_vector_fields(DATA / "openpiv_txt/exp1_001_b.txt")
    with pytest.raises(InputError, match="m_per_px"):
        P.to_si(ds, P.ImportOptions(center=(0.0, 0.0), radius=100.0))
    with pytest.raises(InputError, match="dt_s"):
        P.to_si(ds, P.ImportOptions(center=(0.0, 0.0), radius=100.0, m_per_px=1e-4))
    X, Y, vX, vY, valid, R_m, _ = P.to_si(
        ds, P.ImportOptions(center=(0.0, 0.0), radius=1000.0, m_per_px=1e-4, dt_s=0.01))
    u = np.asarray(ds.transpose("t", "y", "x")["u"])
    np.testing.assert_allclose(vX, u * 1e-4 / 0.01)
    np.testing.assert_allclose(vY, -np.asarray(ds.transpose("t", "y", "x")["v"]) * 1e-2)
    with pytest.raises(InputError, match="center"):
        P.ImportOptions.from_dict({"radius": 3})


# -- a drum flow written as OpenPIV vectors ------------------------------------------------

TRUTH = dict(theta_deg=28.0, R_m=0.1, H_m=0.09, d_m=0.004, omega_rad_s=4 * 2 * math.pi / 60,
             k=1.0, xi=2.0, z_s_m=0.05, lambda_m=0.027)
PX = dict(cx=400.0, cy=300.0, m_per_px=0.1 / 250.0, dt_s=1 / 60.0, step=8.0)


def _model_field(rotation="ccw", jitter=0.0, seed=0):
    """Vectors of the prescribed drum flow (solid body + v_r(z) e_x) on a pixel grid, y down."""
    from drumpiv.camera.drum_frame import surface_basis, surface_coordinates

    t = TRUTH
    th = math.radians(t["theta_deg"])
    xs = np.arange(PX["cx"] - 256, PX["cx"] + 257, PX["step"])
    ys = np.arange(PX["cy"] - 256, PX["cy"] + 257, PX["step"])
    xx, yy = np.meshgrid(xs, ys)
    m = PX["m_per_px"]
    X, Y = (xx - PX["cx"]) * m, -(yy - PX["cy"]) * m
    _, z = surface_coordinates(X, Y, th, rotation, t["R_m"])
    inside = (np.hypot(X, Y) < t["R_m"] * 0.995) & (z < t["H_m"]) & (z > 0)
    zc = np.clip(z, 0, t["H_m"])
    geo = dict(theta_rad=th, H_m=t["H_m"], R_m=t["R_m"], d_m=t["d_m"],
               omega_rad_s=t["omega_rad_s"], k=t["k"], xi=t["xi"], z_s_m=t["z_s_m"],
               lambda_m=t["lambda_m"])
    vr = velocity_profile(zc, **geo) - drum_velocity(zc, t["omega_rad_s"], t["R_m"])
    w = t["omega_rad_s"] * (1 if rotation == "ccw" else -1)
    e_x, _ = surface_basis(th, rotation)
    vX = -w * Y + vr * e_x[0]
    vY = w * X + vr * e_x[1]
    rng = np.random.default_rng(seed)
    vX = vX + jitter * rng.normal(size=vX.shape)
    u_px = vX / m * PX["dt_s"]
    v_px = -vY / m * PX["dt_s"]  # image y down
    u_px[~inside] = np.nan
    v_px[~inside] = np.nan
    return xx, yy, u_px, v_px, geo


def _write_openpiv(path, xx, yy, u, v):
    table = np.column_stack([xx.ravel(), yy.ravel(), u.ravel(), v.ravel(),
                             np.full(xx.size, 30.0)])
    np.savetxt(path, table, fmt="%.6f", delimiter="\t")
    return path


def _opts(**kw):
    return P.ImportOptions(center=(PX["cx"], PX["cy"]), radius=TRUTH["R_m"] / PX["m_per_px"],
                           y_axis="down", position_unit="px", velocity_unit="px/frame",
                           m_per_px=PX["m_per_px"], dt_s=PX["dt_s"], **kw)


@pytest.mark.parametrize("rotation", ["ccw", "cw"])
def test_a_model_drum_flow_gives_the_model_in_sigma(tmp_path, rotation):
    xx, yy, u, v, geo = _model_field(rotation)
    f = _write_openpiv(tmp_path / "field_0001.txt", xx, yy, u, v)
    ds = P.read_vector_fields(f)
    X, Y, vX, vY, valid, R_m, _ = P.to_si(ds, _opts())
    assert valid.sum() == np.isfinite(u).sum()  # pivpy's NaN -> 0 undone: masked stay masked
    # theta given, rotation read from the flow
    fields, surf, rot = P.slice_fields(X, Y, vX, vY, valid, R_m=R_m,
                                       theta_rad=geo["theta_rad"], rotation="auto",
                                       slice_width_m=6 * TRUTH["d_m"])
    assert rot == rotation
    fld = fields[0]
    ok = fld.valid
    expect = velocity_profile(fld.z_m[ok], **geo)
    np.testing.assert_allclose(fld.vx_m_s[ok], expect, atol=1e-5 * np.max(np.abs(expect)))
    # across the surface only the solid rotation's part, Omega x_s off the axis of Sigma
    np.testing.assert_allclose(np.abs(fld.vz_m_s[ok]),
                               TRUTH["omega_rad_s"] * np.abs(fld.x_s_m[ok]), rtol=1e-3, atol=1e-7)
    step = PX["step"] * PX["m_per_px"]
    assert abs(surf["H_m"][0] - TRUTH["H_m"]) < step
    # theta and rotation from the edge of the valid vectors
    fields, surf, rot = P.slice_fields(X, Y, vX, vY, valid, R_m=R_m, theta_rad=None,
                                       rotation="auto", slice_width_m=6 * TRUTH["d_m"])
    assert rot == rotation
    assert abs(surf["theta_deg"][0] - TRUTH["theta_deg"]) < 1.0


def test_a_folder_of_vector_files_gives_a_profile_and_a_batch_row(tmp_path):
    from drumpiv.campaign import batch as B

    rows = []
    for rep in (1, 2, 3):
        folder = tmp_path / f"piv_r{rep}"
        folder.mkdir()
        for i in range(4):
            xx, yy, u, v, geo = _model_field("ccw", jitter=0.002, seed=10 * rep + i)
            _write_openpiv(folder / f"B{i:05d}.txt", xx, yy, u, v)
        rows.append({"video": folder.name, "eta": 0.2, "omega_rpm": 4.0, "repeat": rep,
                     "theta_deg": TRUTH["theta_deg"]})
    man = tmp_path / "m.csv"
    pd.DataFrame(rows).to_csv(man, index=False)
    cfg = tmp_path / "b.toml"
    cfg.write_text(
        f"grain_diameter_m = {TRUTH['d_m']}\ndrum_diameter_m = {2 * TRUTH['R_m']}\nk = 1.0\n"
        "[piv_import]\n"
        f"center = [{PX['cx']}, {PX['cy']}]\nradius = {TRUTH['R_m'] / PX['m_per_px']}\n"
        f"position_unit = 'px'\nvelocity_unit = 'px/frame'\nm_per_px = {PX['m_per_px']}\n"
        f"dt_s = {PX['dt_s']}\n"
    )
    res, _ = B.run_batch(man, tmp_path / "out", config=cfg, figures=False)
    row = res.results.iloc[0]
    H = row["H_m"]
    assert row["n_repeats"] == 3 and abs(row["theta_deg"] - TRUTH["theta_deg"]) < 1e-9
    assert abs(H - TRUTH["H_m"]) < PX["step"] * PX["m_per_px"]
    z0_true = (TRUTH["z_s_m"] + TRUTH["lambda_m"]) / TRUTH["H_m"]
    assert abs(row["z0_over_H"] - z0_true) < 0.03
    assert abs(row["lambda_over_H"] / (TRUTH["lambda_m"] / TRUTH["H_m"]) - 1) < 0.2


def test_pivpy_loses_the_pivlab_example_positions_and_we_say_so():
    with pytest.raises(InputError, match="coordinates as one value"):
        P.read_vector_fields(DATA / "pivlab/test_pivlab.mat")


def test_an_insight_file_goes_through_sigma_and_the_profile():
    """pivpy's Insight example (mm, m/s, y up) as one imported run, a drum laid over it."""
    from drumpiv.pipeline.settings import AnalyzeSettings

    path = DATA / "Insight/Run000001.T000.D000.P000.H001.L.vec"
    ds = P.read_vector_fields(path)
    x, y = ds["x"].values, ds["y"].values
    center = (float(x.mean()), float(y.max()))  # the field is the drum's lower half
    radius = float(x.max() - x.min()) / 2
    opts = {"center": list(center), "radius": radius, "y_axis": "up", "theta_deg": 20.0}
    st = AnalyzeSettings(grain_diameter_m=0.5e-3, omega_rad_s=0.3, drum_diameter_m=2e-3 * radius,
                         rotation="ccw", bin_d=1.0, slice_width_d=10.0)
    res = P.measure_vectors(path, st, opts)
    assert res.n_pairs == 1 and res.rotation == "ccw"
    assert (res.surface["theta_deg"] == 20.0).all()
    prof = res.profile
    assert np.isfinite(prof.vx_m_s).any() and prof.n.sum() > 0
    # every binned vector is a valid vector of Sigma
    X, Y, vX, vY, valid, R_m, _ = P.to_si(ds, P.ImportOptions.from_dict(opts))
    x_s, z = P.surface_coordinates(X, Y, np.radians(20.0), "ccw", R_m)
    in_sigma = valid[0] & (np.abs(x_s) <= 5 * 0.5e-3) & (z >= 0) & (z <= res.surface["H_m"][0])
    assert prof.n.sum() == in_sigma.sum()


def test_the_surface_angle_taken_from_the_images(tmp_path):
    """Vectors in image pixels plus the recording's frames: theta detected as analyze does."""
    import cv2

    from drumpiv.pipeline.settings import AnalyzeSettings
    from drumpiv.synthetic.synth import drum_frame

    R_px = TRUTH["R_m"] / PX["m_per_px"]
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(3):
        img, truth = drum_frame((600, 800), center_px=(PX["cx"], PX["cy"]), radius_px=R_px,
                                theta_deg=TRUTH["theta_deg"], rotation="ccw",
                                h_over_r=TRUTH["H_m"] / TRUTH["R_m"],
                                grain_diameter_px=TRUTH["d_m"] / PX["m_per_px"], seed=i)
        cv2.imwrite(str(frames / f"img{i:03d}.png"), img)
    vec = tmp_path / "vectors"
    vec.mkdir()
    xx, yy, u, v, geo = _model_field("ccw")
    _write_openpiv(vec / "B00001.txt", xx, yy, u, v)
    st = AnalyzeSettings(grain_diameter_m=TRUTH["d_m"], omega_rad_s=TRUTH["omega_rad_s"],
                         drum_diameter_m=2 * TRUTH["R_m"])
    opts = dict(center=[PX["cx"], PX["cy"]], radius=R_px, position_unit="px",
                velocity_unit="px/frame", m_per_px=PX["m_per_px"], dt_s=PX["dt_s"],
                images=str(frames))
    res = P.measure_vectors(vec, st, opts)
    assert res.rotation == "ccw" and "images (3 frames)" in res.drum.source
    assert abs(res.surface["theta_deg"][0] - TRUTH["theta_deg"]) < 0.3
    with pytest.raises(InputError, match="image pixels"):
        P.measure_vectors(vec, st, {**opts, "y_axis": "up"})
