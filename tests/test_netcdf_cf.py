"""drumpiv's netCDF files are CF-1.10: they open in xarray, say what every variable is, spell
units one way (UDUNITS, checked with cf_units), put repeats on one ``run`` dimension, keep the
fit values as variables and are compressed."""

from __future__ import annotations

import json
from pathlib import Path

import _batch_fake as F
import cf_units
import h5py
import numpy as np
import pandas as pd
import pytest
import xarray as xr

from drumpiv import cf
from drumpiv.campaign import batch as B
from drumpiv.dem.analysis import (
    LEGACY_COLUMNS,
    normalize_profile_columns,
    read_profiles_csv,
    stress_model_check,
)
from drumpiv.dem.states import StateWriter, read_states
from drumpiv.pipeline.combine import combine_runs, fit_condition
from drumpiv.pipeline.outputs import write_outputs
from drumpiv.pipeline.run import AnalyzeResult
from drumpiv.pipeline.settings import AnalyzeSettings


def _assert_cf(ds: xr.Dataset) -> None:
    """cf.problems finds nothing, and each unit is a unit UDUNITS itself knows."""
    assert cf.problems(ds) == []
    assert ds.attrs["Conventions"] == "CF-1.10"
    for name in ds.variables:
        u = ds[name].attrs.get("units")
        if u is not None:
            assert cf_units.Unit(u).is_udunits(), (name, u)
    assert not [d for d in ds.dims if d.startswith("frame_run")]


def _compressed(path: Path, names) -> None:
    with h5py.File(path, "r") as f:
        for n in names:
            assert f[n].compression == "gzip", n


@pytest.fixture
def analysis_nc(tmp_path):
    """analysis.nc of two fake repeats of different lengths (no video decoding)."""
    t = F.truth_of(0.0, 2.0)
    settings = AnalyzeSettings(grain_diameter_m=F.D_M, drum_diameter_m=2 * F.R_M,
                               omega_rad_s=t["omega_rad_s"])
    runs = [F.fake_measure(str(F.write_fake_video(tmp_path / f"v{i}.json", seed=i, **t)),
                           settings) for i in range(2)]
    runs[1].surface = runs[1].surface.iloc[:20].copy()  # a shorter second repeat
    cond = combine_runs(runs, settings)
    res = AnalyzeResult(settings, cond, fit_condition(cond, settings), {},
                        [{"path": r.path} for r in runs])
    out = tmp_path / "out"
    write_outputs(res, out, figures=False)
    return out, runs


def test_analysis_nc_round_trip_and_cf(analysis_nc):
    out, runs = analysis_nc
    with xr.open_dataset(out / "analysis.nc", engine="h5netcdf") as ds:
        _assert_cf(ds)
        prof = pd.read_csv(out / "profile.csv")
        np.testing.assert_allclose(ds["vx"].values, prof["vx_m_s"], rtol=1e-7)
        assert ds["vx"].attrs["units"] == "m s-1" and ds["z"].attrs["units"] == "m"
        # the repeats on one run dimension, the shorter one padded with missing values
        assert ds["theta"].dims == ("run", "frame") and ds.sizes["run"] == 2
        assert list(ds["video"].values) == [Path(r.path).name for r in runs]
        for i, r in enumerate(runs):
            m = len(r.surface)
            np.testing.assert_allclose(ds["theta"].values[i, :m], r.surface["theta_deg"])
            np.testing.assert_allclose(ds["time"].values[i, :m], r.surface["time_s"])
            assert np.all(np.isnan(ds["theta"].values[i, m:]))
            assert np.all(ds["ok"].values[i, :m] == 1) and np.all(np.isnan(ds["ok"].values[i, m:]))
        assert ds["theta"].attrs["units"] == "degree"
        # every number of fit.json is a variable with its units, not JSON in an attribute
        fit = json.loads((out / "fit.json").read_text())
        for key in ("z_s_m", "lambda_m", "z0_over_H", "theta_deg", "omega_rad_s", "rmse_m_s"):
            assert float(ds[key]) == pytest.approx(fit[key], rel=1e-12), key
        want = {"z_s_m": "m", "omega_rad_s": "rad s-1", "rmse_m_s": "m s-1",
                "theta_deg": "degree", "z0_over_H": "1"}
        assert {k: ds[k].attrs["units"] for k in want} == want
        assert ds.attrs["rotation"] == fit["rotation"] and ds.attrs["quality"] == fit["quality"]
    _compressed(out / "analysis.nc", ["vx", "theta", "ok"])
    with h5py.File(out / "analysis.nc", "r") as f:
        assert f["ok"].dtype == np.int8  # a flag, stored small


def test_results_nc_round_trip_and_cf(tmp_path):
    man = F.write_campaign(tmp_path)
    res, _ = B.run_batch(man, tmp_path / "out", config={"grain_diameter_m": F.D_M,
                                                        "drum_diameter_m": 2 * F.R_M, "k": 1.0},
                         measure=F.fake_measure, figures=False)
    path = tmp_path / "out" / "results.nc"
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        _assert_cf(ds)
        tab = pd.read_csv(tmp_path / "out" / "results.csv")
        np.testing.assert_allclose(np.sort(ds["z0_over_H"].values), np.sort(tab["z0_over_H"]))
        np.testing.assert_allclose(ds["omega"].values, ds["omega_rpm"].values * 2 * np.pi / 60)
        assert ds["omega"].attrs["units"] == "rad s-1"
        assert float(ds["k_global"]) == pytest.approx(res.k)
    _compressed(path, ["vx", "vx_model"])


def test_dem_nc_is_cf_float32_and_compressed(tmp_path):
    n = 64
    static = {k: np.full(n, 1e-3) for k in ("radius_m", "r0_m", "mass_kg", "inertia_kg_m2")}
    w = StateWriter(tmp_path / "dem.nc", static, {"eta": 0.0, "R_m": 0.1, "rotation": "cw"})
    rng = np.random.default_rng(0)
    saved = []
    for k in range(4):
        g = {name: rng.uniform(-0.1, 0.1, n) for name in
             ("x_m", "y_m", "angle_rad", "vx_m_s", "vy_m_s", "omega_rad_s",
              "M_xx", "M_xy", "M_yx", "M_yy")}
        g["n_contacts"] = rng.integers(0, 4, n)
        saved.append(g)
        w.append(0.1 * k + 1e-9, 0.01 * k, g, {"kinetic_energy_J": 1.0})
    w.close()
    with read_states(tmp_path / "dem.nc") as ds:
        _assert_cf(ds)
        assert ds["x_m"].dtype == np.float32 and ds["time_s"].dtype == np.float64
        assert ds["vx_m_s"].attrs["units"] == "m s-1"
        # float32 keeps 7 digits: 1e-8 m on a 0.1 m drum
        np.testing.assert_allclose(ds["x_m"].values[2], saved[2]["x_m"], rtol=1e-6, atol=1e-9)
        np.testing.assert_array_equal(ds["time_s"].values, 0.1 * np.arange(4) + 1e-9)
    _compressed(tmp_path / "dem.nc", ["x_m", "n_contacts", "time_s"])


def test_old_pa_column_names_are_still_read(tmp_path):
    new = pd.DataFrame({"z_m": np.linspace(0.001, 0.05, 20), "phi": 0.8,
                        "sigma_zz_N_m": np.linspace(5, 0.1, 20),
                        "sigma_xz_N_m": np.linspace(3, 0.05, 20),
                        "sigma_xx_N_m": np.linspace(5, 0.1, 20)})
    old = new.rename(columns={v: k for k, v in LEGACY_COLUMNS.items()})
    assert "sigma_zz_Pa" in old.columns
    old.to_csv(tmp_path / "profiles.csv", index=False)
    back = read_profiles_csv(tmp_path / "profiles.csv")
    assert list(back.columns) == list(new.columns)
    pd.testing.assert_frame_equal(normalize_profile_columns(old), new)
    kw = dict(theta_rad=0.5, H_m=0.05, rho0_kg_m2=2.0, d_m=0.002)
    _, err_old = stress_model_check(old, **kw)
    _, err_new = stress_model_check(new, **kw)
    assert err_old == err_new and np.isfinite(err_new["sigma_zz_rms_rel"])


def test_problems_names_what_is_missing():
    ds = xr.Dataset({"v": ("x", np.ones(3), {"units": "m/s"}), "w": ("x", np.ones(3))})
    ds.attrs["settings_json"] = json.dumps({"a": 1})
    found = " | ".join(cf.problems(ds))
    for piece in ("Conventions", "v: no long_name", "v: units 'm/s'", "w: no units",
                  "settings_json holds JSON"):
        assert piece in found


_NO_DASK_SCRIPT = """
import sys
import numpy as np
import xarray as xr
from drumpiv.io import write_netcdf

ds = xr.Dataset({"v": ("z", np.arange(5.0), {"units": "m s-1"})}, attrs={"title": "t"})
write_netcdf(ds, sys.argv[1], {"v": {"zlib": True}})
assert "distributed" not in sys.modules, "distributed imported"  # nor left hidden (None)
back = xr.open_dataset(sys.argv[1], engine="h5netcdf")
assert np.array_equal(back["v"].values, np.arange(5.0)) and back["v"].attrs["units"] == "m s-1"
import distributed  # importable again after the write
print("ok")
"""


def test_write_netcdf_does_not_import_dask(tmp_path):
    """xarray's to_netcdf imports dask.distributed to ask whether a dask client is active;
    drumpiv's writer must not pay that where none can be, and must leave it importable."""
    import subprocess
    import sys

    pytest.importorskip("distributed")
    res = subprocess.run([sys.executable, "-c", _NO_DASK_SCRIPT, str(tmp_path / "a.nc")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]


def test_write_netcdf_with_dask_loaded_and_chunked_data(tmp_path):
    """With dask.distributed imported (a batch on a dask scheduler) the write is xarray's
    own; chunked variables are written whole."""
    da = pytest.importorskip("dask.array")
    pytest.importorskip("distributed")
    from drumpiv.io import write_netcdf

    ds = xr.Dataset({"v": ("z", da.arange(6.0, chunks=3))})
    path = write_netcdf(ds, tmp_path / "b.nc")
    with xr.open_dataset(path, engine="h5netcdf") as back:
        assert np.array_equal(back["v"].values, np.arange(6.0))
    assert not list(tmp_path.glob(".*part"))  # the temporary is gone
