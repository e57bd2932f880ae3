"""fit_warnings: a fit whose own errors exceed the promised accuracy says so (fit_uncertain)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from drumpiv.model import equations as model
from drumpiv.model.fit import fit_profile
from drumpiv.pipeline.combine import Z0_OVER_H_ERR_MAX, fit_warnings

# random-013 of the fast random suite (tests/_robustness.py RANDOM_FAST[13]): a bed 4.5 grains
# deep (d = 27 px), its measured profile as analyze fitted it (the 8 bins z <= 0.95 H_Sigma,
# their standard errors) and the geometry the fit used. Truth z0/H = 0.88, lambda/H = 0.40;
# this profile fits to z0/H = 1.01, lambda/H = 0.66.
GEO13 = dict(theta_rad=math.radians(33.906), H_m=0.129084, R_m=0.14, d_m=0.0277784,
             omega_rad_s=0.905519)
Z13 = [0.02083, 0.03472, 0.04861, 0.0625, 0.07639, 0.09028, 0.10417, 0.11806]
V13 = [-0.10923, -0.09809, -0.08192, -0.06291, -0.04507, -0.02245, 0.02233, 0.0394]
S13 = [0.00049, 0.00082, 0.00061, 0.00105, 0.00044, 0.00093, 0.00065, 0.00054]


def test_model_profile_gives_no_warning():
    # the model itself in 40 bins with 0.1 % of Omega R noise
    z = np.linspace(0.02, 0.95, 40) * GEO13["H_m"]
    v = model.velocity_profile(z, **GEO13, k=2.0, xi=2.0, z_s_m=0.48 * GEO13["H_m"],
                               lambda_m=0.4 * GEO13["H_m"])
    v = v + np.random.default_rng(0).normal(0.0, 1.3e-4, z.size)
    fit = fit_profile(z, v, **GEO13, k=2.0, xi=2.0, sem_m_s=np.full(z.size, 1.3e-4))
    assert fit.z0_over_H_err < 0.1 * Z0_OVER_H_ERR_MAX
    assert fit_warnings(fit) == []


def test_coarse_bed_profile_is_fit_uncertain():
    fit = fit_profile(Z13, V13, **GEO13, k=2.0, xi=2.0, sem_m_s=S13)
    assert fit.z0_over_H_err > Z0_OVER_H_ERR_MAX  # 0.065 measured
    (w,) = fit_warnings(fit)
    assert w["code"] == "fit_uncertain"
    assert "z0/H" in w["message"] and "4.6 d" in w["message"]


def test_too_few_bins_is_refused_with_its_cause():
    """A bed a few grains deep at Sigma (random scene 005: H = 3.6 d) leaves fewer bins than
    the fit needs: the refusal says how deep the bed is and what to try, not only a count."""
    from drumpiv.errors import InputError
    from drumpiv.model.fit import MIN_POINTS
    from drumpiv.pipeline.combine import _enough_bins
    from drumpiv.pipeline.settings import AnalyzeSettings

    s = AnalyzeSettings(grain_diameter_m=0.01, bin_d=0.5, drum_diameter_m=0.28)
    _enough_bins(MIN_POINTS, 0.036, s)  # enough: nothing said
    with pytest.raises(InputError) as e:
        _enough_bins(MIN_POINTS - 1, 0.036, s)
    msg = str(e.value)
    assert f"{MIN_POINTS - 1} measured bins" in msg and "3.6 grain diameters" in msg
    assert "--bin-d" in msg


def test_errors_shared_by_bins_under_one_window_are_counted():
    """Bins closer than a PIV window share its grains, so their errors are correlated: the
    chi2-scaled fit error, which takes them as independent, is sqrt(w) too small for noise
    averaged over w bins (Monte Carlo, 200 profiles: the scatter of z0/H is the truth), and
    ``fit_warnings`` counts the window (random-1058: +- 0.027 -> 0.037, 0.049 off)."""
    geo = dict(theta_rad=math.radians(33.0), H_m=0.13, R_m=0.14, d_m=0.0108, omega_rad_s=0.9)
    H, d, w = geo["H_m"], geo["d_m"], 3
    z = np.arange(0.25 * d, 0.95 * H, 0.5 * d)
    v = model.velocity_profile(z, **geo, k=2.0, xi=2.0, z_s_m=0.48 * H, lambda_m=0.4 * H)
    rng = np.random.default_rng(1)
    fits = []
    for _ in range(200):
        shared = np.convolve(rng.normal(0.0, 2e-3, z.size + w - 1), np.ones(w) / math.sqrt(w),
                             "valid")  # each bin the mean of w window's worth, std 2e-3
        fits.append(fit_profile(z, v + shared, **geo, k=2.0, xi=2.0,
                                sem_m_s=np.full(z.size, 2e-3)))
    scatter = np.std([f.z0_over_H for f in fits])
    reported = np.median([f.z0_over_H_err for f in fits])
    assert scatter / reported > 1.4  # the fit alone is too sure
    assert math.sqrt(w) * reported == pytest.approx(scatter, rel=0.2)
    # a fit within the bar by its own error, outside it counting two bins per window
    fit = fits[0]
    sure = replace(fit, z0_over_H_err=0.8 * Z0_OVER_H_ERR_MAX, lambda_over_H_err=0.0)
    assert fit_warnings(sure) == [] and fit_warnings(sure.with_correlated_bins(1.0)) == []
    (warn,) = fit_warnings(sure.with_correlated_bins(2.0))
    assert warn["code"] == "fit_uncertain" and "2.0 bins per PIV window" in warn["message"]
    assert f"+- {0.8 * Z0_OVER_H_ERR_MAX * math.sqrt(2):.3f}" in warn["message"]


def test_window_bins_from_the_grain_size():
    """20 px grains get 16 px tall last-pass windows (docs of window_sizes_for_grain: 16x64 for
    15-20 px grains): 1.6 bins of 0.5 d each; bins taller than a window count as one."""
    from drumpiv.pipeline.combine import window_bins
    from drumpiv.pipeline.settings import AnalyzeSettings

    s = AnalyzeSettings(grain_diameter_m=0.02, bin_d=0.5, drum_diameter_m=0.28)
    assert window_bins(s, 1e-3) == pytest.approx(1.6)
    coarse = AnalyzeSettings(grain_diameter_m=0.02, bin_d=2.0, drum_diameter_m=0.28)
    assert window_bins(coarse, 1e-3) == 1.0


def test_fit_json_errors_count_the_window():
    """fit_condition's fit carries errors sqrt(window bins) larger (the Monte Carlo above: the
    scatter of z0/H is sqrt(w) times the independent-bin error), every 1-sigma error alike,
    the bootstrap intervals over repeats not; fit_warnings judges the errors it carries."""
    geo = dict(theta_rad=math.radians(33.0), H_m=0.13, R_m=0.14, d_m=0.0108, omega_rad_s=0.9)
    H, d = geo["H_m"], geo["d_m"]
    z = np.arange(0.25 * d, 0.95 * H, 0.5 * d)
    v = model.velocity_profile(z, **geo, k=2.0, xi=2.0, z_s_m=0.48 * H, lambda_m=0.4 * H)
    v = v + np.random.default_rng(2).normal(0.0, 2e-2, z.size)  # z0/H +- 0.022 alone
    raw = fit_profile(z, v, **geo, k=2.0, xi=2.0, sem_m_s=np.full(z.size, 2e-3))
    fit = raw.with_correlated_bins(2.25)
    assert fit.error_inflation == pytest.approx(1.5)
    for k in ("z_s_err_m", "lambda_err_m", "z0_err_m", "lambda_over_H_err", "z0_over_H_err"):
        assert getattr(fit, k) == pytest.approx(1.5 * getattr(raw, k), rel=1e-12)
    assert (fit.z_s_m, fit.lambda_m, fit.z0_over_H_ci) == (raw.z_s_m, raw.lambda_m,
                                                            raw.z0_over_H_ci)
    assert fit.to_dict()["error_inflation"] == pytest.approx(1.5)
    assert raw.with_correlated_bins(0.5) is raw  # windows shorter than a bin: as they are
    assert fit_warnings(raw) == []  # within the bar taking the bins as independent ...
    (warn,) = fit_warnings(fit)  # ... outside it counting the window
    assert "2.2 bins per PIV window" in warn["message"]
    assert f"+- {fit.z0_over_H_err:.3f}" in warn["message"]
