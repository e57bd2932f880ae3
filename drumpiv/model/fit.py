"""Fits of the paper's velocity model to measured profiles, with honest uncertainties.

* :func:`fit_profile` - one run: z_s and lambda with k and xi fixed (the paper's Section IV
  procedure), bounded least squares from several starts, standard errors from the Jacobian, a
  bootstrap interval over repeats.
* :func:`fit_global_k` - one k over many runs, each with its own (z_s, lambda): the residual
  curve chi2(k) and a profile-likelihood (F-test) confidence interval.
* :func:`fit_dem_mode` and :func:`fit_packing_fraction` - Section III: z_s from phi(z), then
  xi and lambda from the velocity profile and the fluidity relation F(phi(z)) ~ f(z) together.
* :func:`fit_global_k_dem` - Section III's k: one k over many DEM runs, each with z_s from
  phi(z) and its own xi (or xi fixed) and lambda, with a confidence interval.
* :func:`fit_profile_free` - all four parameters (k, xi, z_s, lambda) free.
* :func:`compare_models` - the same profile fitted by classic alternatives, with AIC and BIC.

Input units are SI (m, m/s, rad, rad/s). Bad input raises :class:`drumpiv.errors.InputError`.
See ``docs/model.md`` for the procedures and the choices behind them.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd
from scipy import optimize, special

from drumpiv.errors import InputError
from drumpiv.model import equations as model

log = logging.getLogger(__name__)

__all__ = [
    "MIN_POINTS",
    "ProfileData",
    "ProfileFit",
    "GlobalKFit",
    "PackingFit",
    "DemFit",
    "validate_profile",
    "fit_profile",
    "fit_profile_free",
    "fit_global_k",
    "fit_packing_fraction",
    "fit_dem_mode",
    "DemRunData",
    "DemGlobalKFit",
    "fit_global_k_dem",
    "compare_models",
]

MIN_POINTS = 6
_REL_BOUND_TOL = 1e-4  # a parameter within this fraction of its range of a bound is "at bound"
# A parameter the data do not pin: its 1-sigma error above this fraction of its scale (H for the
# heights z_s and z0, the value itself for lambda and k), or two free parameters correlated
# beyond _CORR_UNPINNED (only a combination of them is measured; the values are arbitrary).
_REL_ERR_UNPINNED = 0.5
_CORR_UNPINNED = 0.999


# --------------------------------------------------------------------------------------------
# Input validation
# --------------------------------------------------------------------------------------------


@dataclass
class _Clean:
    z: np.ndarray
    v: np.ndarray
    sem: np.ndarray | None
    sigma: np.ndarray  # weights used: sem, or ones
    keep: np.ndarray  # indices of the kept points in the caller's arrays (sorted by z)


def _f_ppf(q: float, dfn: int, dfd: int) -> float:
    """The F distribution's quantile ``q`` (``scipy.stats.f.ppf(q, dfn, dfd)``).

    ``scipy.special.fdtri`` is the same function without ``scipy.stats``, whose import was
    0.3-0.5 s of CPU in every ``analyze`` (the profile interval was its only use here).
    """
    return float(special.fdtri(dfn, dfd, q))



def _as_1d(name, a):
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 1:
        raise InputError(f"{name} must be a 1-D array; got shape {arr.shape}")
    return arr


def _check_scalars(theta_rad, H_m, R_m, d_m, omega_rad_s):
    for name, val in [("theta", theta_rad), ("H", H_m), ("R", R_m), ("d", d_m),
                      ("omega", omega_rad_s)]:
        if val is None or not np.isfinite(val):
            raise InputError(f"{name} must be a finite number; got {val!r}")
    if not 0.0 < theta_rad < 0.5 * np.pi:
        raise InputError(
            f"the surface angle theta must lie in (0, 90) degrees; got {np.degrees(theta_rad):.4g}"
        )
    if H_m <= 0 or R_m <= 0 or d_m <= 0:
        raise InputError(f"H, R and d must be positive; got H={H_m}, R={R_m}, d={d_m}")
    if H_m > 2.0 * R_m * (1 + 1e-9):
        raise InputError(
            f"the bed height H={H_m:.4g} m exceeds the drum diameter 2R={2 * R_m:.4g} m"
        )
    if d_m >= H_m:
        raise InputError(f"the grain diameter d={d_m:.4g} m is not smaller than H={H_m:.4g} m")
    if omega_rad_s < 0:
        raise InputError(f"omega is a magnitude and must be >= 0; got {omega_rad_s}")


def _noise_estimate(v):
    # robust noise of a smooth profile from its second differences (var(d2) = 6 sigma^2)
    d2 = np.diff(v, 2)
    if d2.size < 3:
        return 0.0
    return 1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0)


FLOW_MIN_FRACTION_OF_OMEGA_R = 0.1


def validate_profile(
    z_m, vx_m_s, *, theta_rad, H_m, R_m, d_m, omega_rad_s, sem_m_s=None, z_min_m=None,
    z_max_m=None, min_points=MIN_POINTS, require_flow=True,
):
    """Check a measured profile and return it cleaned (range-cut, sorted by z).

    Parameters
    ----------
    z_m, vx_m_s : array_like
        Heights above the wall (m) and downhill velocities (m/s), same length.
    theta_rad, H_m, R_m, d_m, omega_rad_s : float
        Surface angle, bed height, drum radius, grain diameter, drum speed.
    sem_m_s : array_like, optional
        Standard errors of vx (m/s); finite and positive (zeros are raised to the smallest
        positive value, since a zero error would give a point infinite weight).
    z_min_m, z_max_m : float, optional
        Keep only points with z_min <= z <= z_max (applied before the other checks on z).
    min_points : int
        Fewest points accepted.
    require_flow : bool
        Raise if no flowing layer stands out of the noise above solid-body rotation.

    Returns
    -------
    _Clean
        Arrays ``z, v, sem, sigma, keep``.

    Raises
    ------
    InputError
        Mismatched lengths, NaN or inf, too few points, z outside [0, H], bad scalars,
        or (``require_flow``) a profile with no flowing layer.
    """
    _check_scalars(theta_rad, H_m, R_m, d_m, omega_rad_s)
    z = _as_1d("z", z_m)
    v = _as_1d("vx", vx_m_s)
    if z.shape != v.shape:
        raise InputError(f"z and vx have different lengths ({z.size} and {v.size})")
    sem = None
    if sem_m_s is not None:
        sem = _as_1d("vx_sem", sem_m_s)
        if sem.shape != z.shape:
            raise InputError(f"vx_sem has {sem.size} values but z has {z.size}")
    bad = ~(np.isfinite(z) & np.isfinite(v))
    if sem is not None:
        bad |= ~np.isfinite(sem)
    if bad.any():
        rows = np.flatnonzero(bad)
        raise InputError(
            f"the profile contains NaN or inf at {rows.size} point(s) (rows {rows[:8].tolist()}"
            f"{'...' if rows.size > 8 else ''}); remove or fill them before fitting"
        )
    idx = np.arange(z.size)
    sel = np.ones(z.size, bool)
    if z_min_m is not None:
        sel &= z >= z_min_m
    if z_max_m is not None:
        sel &= z <= z_max_m
    idx = idx[sel]
    if idx.size < min_points:
        raise InputError(
            f"too few points to fit: {idx.size} (need at least {min_points})"
            + (" after the z range cut" if (z_min_m is not None or z_max_m is not None) else "")
        )
    zz = z[idx]
    tol = 1e-9 * H_m
    if zz.min() < -tol or zz.max() > H_m + tol:
        raise InputError(
            f"z must lie within [0, H] = [0, {H_m:.6g}] m; got [{zz.min():.6g}, {zz.max():.6g}] m"
            " (use z_min/z_max to cut the range)"
        )
    if np.unique(zz).size < min_points:
        raise InputError(f"too few distinct z values to fit: {np.unique(zz).size}")
    order = np.argsort(zz, kind="stable")
    idx = idx[order]
    zz = np.clip(z[idx], 0.0, H_m)
    vv = v[idx]
    ss = None
    if sem is not None:
        ss = sem[idx].copy()
        pos = ss > 0
        if not pos.any():
            raise InputError("every standard error is zero or negative; give positive vx_sem")
        ss[~pos] = ss[pos].min()
    if require_flow:
        vr = vv - model.drum_velocity(zz, omega_rad_s, R_m)
        noise = float(np.median(ss)) if ss is not None else _noise_estimate(vv)
        # Standard errors of a PIV profile miss its systematic error (a few % of the drum speed
        # near the wall and the surface), so a flowing layer must also stand out of the drum's
        # own speed scale: relative velocity above 10 % of Omega R somewhere.
        threshold = max(5.0 * noise, 1e-9 + FLOW_MIN_FRACTION_OF_OMEGA_R * omega_rad_s * R_m)
        n_above = int(np.sum(vr > max(3.0 * noise, threshold / 5)))
        if vr.max() <= threshold or n_above < 2:
            hint = (
                " The relative velocity is negative: check the rotation sense and the sign of vx"
                " (vx is positive downhill)." if vr.min() < -threshold else ""
            )
            raise InputError(
                "no flowing layer: the profile is solid-body rotation -Omega (R - z) within the "
                f"noise (largest relative velocity {vr.max():.3g} m/s, noise {noise:.3g} m/s, "
                f"Omega R = {omega_rad_s * R_m:.3g} m/s); "
                "check Omega, R and H." + hint
            )
    return _Clean(z=zz, v=vv, sem=ss, sigma=ss if ss is not None else np.ones_like(vv), keep=idx)


# --------------------------------------------------------------------------------------------
# Per-run fit
# --------------------------------------------------------------------------------------------


@dataclass
class ProfileFit:
    """Result of a fit of the velocity model to one profile (SI units).

    ``to_dict()`` gives the keys of the design's ``fit.json`` (and more). Errors are 1-sigma
    standard errors from the Jacobian, scaled by the reduced chi^2; ``*_ci_m`` are bootstrap
    95 % intervals over repeats (None without repeats).
    """

    theta_deg: float
    H_m: float
    R_m: float
    d_m: float
    omega_rad_s: float
    k: float
    xi: float
    z_s_m: float
    lambda_m: float
    z0_m: float
    l_m: float
    lambda_over_H: float
    z0_over_H: float
    rmse_m_s: float
    r2: float
    chi2: float
    reduced_chi2: float
    n_points: int
    n_params: int
    weighted: bool
    z_s_err_m: float
    lambda_err_m: float
    z0_err_m: float
    lambda_over_H_err: float
    z0_over_H_err: float
    corr_z_s_lambda: float
    k_err: float | None = None
    xi_err: float | None = None
    at_bound: bool = False
    at_bound_params: list[str] = field(default_factory=list)
    multiple_minima: bool = False
    z_s_ci_m: list[float] | None = None
    lambda_ci_m: list[float] | None = None
    z0_over_H_ci: list[float] | None = None
    lambda_over_H_ci: list[float] | None = None
    n_boot: int = 0
    bootstrap_exact: bool = False
    free_params: list[str] = field(default_factory=lambda: ["z_s_m", "lambda_m"])
    quality: str = "ok"
    quality_reasons: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    g_m_s2: float = model.G_M_S2
    #: What the 1-sigma errors were multiplied by for bins that are not independent
    #: (:meth:`with_correlated_bins`); 1 when the bins are taken as independent.
    error_inflation: float = 1.0
    z_m: np.ndarray | None = field(default=None, repr=False)
    vx_m_s: np.ndarray | None = field(default=None, repr=False)
    sem_m_s: np.ndarray | None = field(default=None, repr=False)

    @property
    def theta_rad(self) -> float:
        return math.radians(self.theta_deg)

    def with_correlated_bins(self, window_bins: float) -> ProfileFit:
        """This fit with 1-sigma errors that count ``window_bins`` bins as one measurement.

        The chi2-scaled errors take the residuals as independent. Bins closer than a PIV
        window share the grains their vectors were correlated on, so the profile holds about
        ``n / window_bins`` independent points, and the errors are ``sqrt(window_bins)`` too
        small (a Monte Carlo of shared-window noise: tests/test_fit_warnings.py). The
        bootstrap intervals over repeats resample whole profiles and are left as they are.
        """
        f = math.sqrt(max(1.0, float(window_bins)))
        if f == 1.0:
            return self

        def scaled(x):
            return None if x is None else float(x) * f

        return replace(self, z_s_err_m=scaled(self.z_s_err_m),
                       lambda_err_m=scaled(self.lambda_err_m), z0_err_m=scaled(self.z0_err_m),
                       lambda_over_H_err=scaled(self.lambda_over_H_err),
                       z0_over_H_err=scaled(self.z0_over_H_err), k_err=scaled(self.k_err),
                       xi_err=scaled(self.xi_err), error_inflation=self.error_inflation * f)

    def predict(self, z_m):
        """The fitted model's v_x at heights ``z_m`` (m/s)."""
        return model.velocity_profile(
            z_m, theta_rad=self.theta_rad, H_m=self.H_m, R_m=self.R_m, d_m=self.d_m,
            omega_rad_s=self.omega_rad_s, k=self.k, xi=self.xi, z_s_m=self.z_s_m,
            lambda_m=self.lambda_m, g_m_s2=self.g_m_s2,
        )

    def residuals(self):
        """Data minus model at the fitted points (m/s)."""
        return self.vx_m_s - self.predict(self.z_m)

    def to_dict(self) -> dict:
        """Plain-JSON dictionary (no arrays) with the fit.json keys of the design."""
        skip = {"z_m", "vx_m_s", "sem_m_s"}
        out = {k: getattr(self, k) for k in self.__dataclass_fields__ if k not in skip}
        return out


class _ProfileProblem:
    """Residuals and Jacobian of one profile for parameters x (subset of z_s, lambda, xi, k)."""

    NAMES = ("z_s_m", "lambda_m", "xi", "k")

    def __init__(self, c: _Clean, *, theta_rad, H_m, R_m, d_m, omega_rad_s, k, xi, g_m_s2,
                 free=("z_s_m", "lambda_m"), z_s_m=None):
        self.c = c
        self.geo = dict(theta_rad=theta_rad, H_m=H_m, R_m=R_m, d_m=d_m, omega_rad_s=omega_rad_s,
                        g_m_s2=g_m_s2)
        self.fixed = {"k": k, "xi": xi, "z_s_m": z_s_m}
        self.free = tuple(free)
        self.cols = [self.NAMES.index(n) for n in self.free]
        self._x = None

    def params(self, x):
        p = dict(self.fixed)
        p.update(dict(zip(self.free, x, strict=True)))
        return p

    def _eval(self, x):
        x = np.asarray(x, float)
        if self._x is None or not np.array_equal(x, self._x):
            p = self.params(x)
            v, jac = model.velocity_profile_and_jacobian(self.c.z, **self.geo, **p)
            self._x = x.copy()
            self._r = (v - self.c.v) / self.c.sigma
            self._J = jac[:, self.cols] / self.c.sigma[:, None]
        return self._r, self._J

    def fun(self, x):
        return self._eval(x)[0]

    def jac(self, x):
        return self._eval(x)[1]


def _relative_integrals(z, H_m, zs_grid, lam_grid, xi):
    """Integrals I(z; z_s, lambda) on a parameter grid, shape (n_grid, n_z): v_r = c(k) I."""
    out = np.empty((zs_grid.size, z.size))
    for i, (zs, lam) in enumerate(zip(zs_grid, lam_grid, strict=True)):
        out[i] = model._integral(z, H_m, xi, zs, lam)
    return out


def _start_grid(H_m, lam_min):
    zs = np.linspace(0.0, 0.95, 14) * H_m
    lam = np.geomspace(lam_min, H_m, 10)
    ZS, LAM = np.meshgrid(zs, lam, indexing="ij")
    return ZS.ravel(), LAM.ravel()


def _at_bound(x, lo, hi, names):
    span = np.asarray(hi) - np.asarray(lo)
    hit = (np.abs(x - lo) <= _REL_BOUND_TOL * span) | (np.abs(hi - x) <= _REL_BOUND_TOL * span)
    return [n for n, h in zip(names, hit, strict=True) if h]


def _covariance(J, cost, n, p):
    dof = max(n - p, 1)
    red = 2.0 * cost / dof
    try:
        cov = np.linalg.pinv(J.T @ J) * red
    except np.linalg.LinAlgError:
        cov = np.full((p, p), np.nan)
    return cov, red


def _local_fit(prob, x0, lo, hi):
    x0 = np.clip(x0, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
    return optimize.least_squares(
        prob.fun, x0, jac=prob.jac, bounds=(lo, hi), method="trf", x_scale=hi - lo,
        xtol=1e-9, ftol=1e-11, gtol=1e-11, max_nfev=200,
    )


def _multistart(prob, starts, lo, hi):
    results = [_local_fit(prob, s, lo, hi) for s in starts]
    best = min(results, key=lambda r: r.cost)
    span = hi - lo
    # "as good": delta chi2 below one reduced chi2 (scale-free, so also for unweighted fits)
    dof = max(best.fun.size - best.x.size, 1)
    tol = max(best.cost / dof, 1e-12 * best.cost, 1e-300)
    multiple = any(
        (r.cost - best.cost) <= tol and np.any(np.abs(r.x - best.x) > 0.05 * span)
        for r in results
    )
    return best, multiple


def _grid_starts(c, H_m, lam_min, xi, v_d, c_k, n_best=3):
    ZS, LAM = _start_grid(H_m, lam_min)
    Ig = _relative_integrals(c.z, H_m, ZS, LAM, xi)
    return ZS, LAM, Ig, _best_grid(Ig, ZS, LAM, c, v_d, c_k, n_best)


def _best_grid(Ig, ZS, LAM, c, v_d, c_k, n_best):
    cost = (((v_d[None, :] + c_k * Ig - c.v[None, :]) / c.sigma[None, :]) ** 2).sum(axis=1)
    order = np.argsort(cost)
    picks = []
    for i in order:
        cand = np.array([ZS[i], LAM[i]])
        if all(np.any(np.abs(cand - q) > 1e-12) for q in picks):
            picks.append(cand)
        if len(picks) == n_best:
            break
    return picks


def _stats(c, vmod, n_params):
    res = c.v - vmod
    rmse = float(np.sqrt(np.mean(res**2)))
    ss_tot = float(np.sum((c.v - c.v.mean()) ** 2))
    r2 = 1.0 - float(np.sum(res**2)) / ss_tot if ss_tot > 0 else float("nan")
    chi2 = float(np.sum((res / c.sigma) ** 2))
    return rmse, r2, chi2, chi2 / max(c.z.size - n_params, 1)


def _quality(at_bound, multiple, r2, weighted, red_chi2):
    if at_bound:
        return "at_bound"
    if multiple:
        return "ambiguous"
    if not np.isfinite(r2) or r2 < 0.9 or (weighted and red_chi2 > 25.0):
        return "poor"
    return "ok"


def _physical_checks(p, err, cov_free, free, *, H_m, z0_m):
    """(quality, reason) of each check a fit can fail although it converged.

    ``z0_above_surface``: the fitted z0 = z_s + lambda lies above the free surface (z0/H > 1):
    the model's flowing layer would start above the grains, so the fit says more about the model
    constants (k, xi) or the data than about the flow. ``unpinned``: a parameter whose error is
    as large as its scale, or two free parameters correlated at about +-1.
    """
    out = []
    if np.isfinite(z0_m) and z0_m > H_m:
        out.append(("z0_above_surface",
                    f"z0 lies above the free surface (z0/H = {z0_m / H_m:.3f} > 1): check k "
                    "(fit it over a batch), H and the profile near the surface"))
    scale = {"z_s_m": H_m, "lambda_m": abs(p["lambda_m"]), "k": abs(p["k"]), "xi": abs(p["xi"])}
    for name in free:
        e = float(err[name])
        if not np.isfinite(e) or e > _REL_ERR_UNPINNED * scale[name]:
            what = "H" if name == "z_s_m" else "its value"
            out.append(("unpinned", f"{name} is not pinned by the data (1-sigma error "
                        f"{e:.3g}, more than {_REL_ERR_UNPINNED:g} x {what})"))
    sd = np.sqrt(np.clip(np.diag(cov_free), 0, None))
    for i in range(len(free)):
        for j in range(i + 1, len(free)):
            if sd[i] > 0 and sd[j] > 0:
                r = cov_free[i, j] / (sd[i] * sd[j])
                if abs(r) > _CORR_UNPINNED:
                    out.append(("unpinned", f"{free[i]} and {free[j]} are correlated at "
                                f"{r:+.3f}: the data pin only a combination of them"))
    return out


def _build_fit(c, prob, res, *, multiple, lo, hi, theta_rad, H_m, R_m, d_m, omega_rad_s, g_m_s2):
    p = prob.params(res.x)
    n, npar = c.z.size, len(prob.free)
    J = prob.jac(res.x)
    cov_free, _ = _covariance(J, res.cost, n, npar)
    # embed in the full (z_s, lambda, xi, k) covariance; fixed parameters have zero variance
    cov = np.zeros((4, 4))
    cov[np.ix_(prob.cols, prob.cols)] = cov_free
    err = dict(zip(_ProfileProblem.NAMES, np.sqrt(np.clip(np.diag(cov), 0, None)), strict=True))
    var_z0 = cov[0, 0] + cov[1, 1] + 2 * cov[0, 1]
    denom = math.sqrt(max(cov[0, 0] * cov[1, 1], 0.0))
    corr = float(cov[0, 1] / denom) if denom > 0 else float("nan")
    vmod = model.velocity_profile(c.z, **prob.geo, **p)
    rmse, r2, chi2, red = _stats(c, vmod, npar)
    bound_hits = _at_bound(res.x, lo, hi, prob.free)
    notes = []
    if bound_hits:
        notes.append(f"parameter(s) at a bound of the fit: {', '.join(bound_hits)}")
    if multiple:
        notes.append("several distinct minima fit about equally well")
    d = model.derived_quantities(z_s_m=p["z_s_m"], lambda_m=p["lambda_m"], xi=p["xi"], H_m=H_m)
    z0_err = math.sqrt(max(var_z0, 0.0))
    quality = _quality(bool(bound_hits), multiple, r2, c.sem is not None, red)
    reasons = []
    if bound_hits:
        reasons.append(f"parameter(s) at a bound of the fit: {', '.join(bound_hits)}")
    if multiple:
        reasons.append("several distinct minima fit about equally well")
    if quality == "poor":
        reasons.append(f"the model fits the data poorly (R2 = {r2:.3f}, reduced chi2 = {red:.3g})")
    for flag, why in _physical_checks(p, err, cov_free, list(prob.free), H_m=H_m,
                                      z0_m=d["z0_m"]):
        reasons.append(why)
        notes.append(why)
        if quality == "ok":
            quality = flag
    return ProfileFit(
        theta_deg=math.degrees(theta_rad), H_m=H_m, R_m=R_m, d_m=d_m, omega_rad_s=omega_rad_s,
        k=float(p["k"]), xi=float(p["xi"]), z_s_m=float(p["z_s_m"]),
        lambda_m=float(p["lambda_m"]), z0_m=d["z0_m"], l_m=d["l_m"],
        lambda_over_H=d["lambda_over_H"], z0_over_H=d["z0_over_H"], rmse_m_s=rmse, r2=r2,
        chi2=chi2, reduced_chi2=red, n_points=n, n_params=npar, weighted=c.sem is not None,
        z_s_err_m=float(err["z_s_m"]), lambda_err_m=float(err["lambda_m"]), z0_err_m=z0_err,
        lambda_over_H_err=float(err["lambda_m"]) / H_m, z0_over_H_err=z0_err / H_m,
        corr_z_s_lambda=corr, k_err=float(err["k"]) if "k" in prob.free else None,
        xi_err=float(err["xi"]) if "xi" in prob.free else None, at_bound=bool(bound_hits),
        at_bound_params=bound_hits, multiple_minima=bool(multiple),
        free_params=list(prob.free), quality=quality, quality_reasons=reasons,
        notes=notes, g_m_s2=g_m_s2, z_m=c.z, vx_m_s=c.v, sem_m_s=c.sem,
    )


def _bounds(H_m, d_m, lambda_min_m):
    lam_min = d_m / 10.0 if lambda_min_m is None else lambda_min_m
    return np.array([0.0, lam_min]), np.array([H_m, H_m]), lam_min


def _fit_clean(c, *, theta_rad, H_m, R_m, d_m, omega_rad_s, k, xi, g_m_s2, lambda_min_m=None,
               grid=None):
    lo, hi, lam_min = _bounds(H_m, d_m, lambda_min_m)
    prob = _ProfileProblem(c, theta_rad=theta_rad, H_m=H_m, R_m=R_m, d_m=d_m,
                           omega_rad_s=omega_rad_s, k=k, xi=xi, g_m_s2=g_m_s2)
    v_d = model.drum_velocity(c.z, omega_rad_s, R_m)
    c_k = model._prefactor(theta_rad, H_m, d_m, k, g_m_s2)
    if grid is None:
        _, _, _, starts = _grid_starts(c, H_m, lam_min, xi, v_d, c_k)
    else:
        starts = _best_grid(grid[2], grid[0], grid[1], c, v_d, c_k, 3)
    res, multiple = _multistart(prob, starts, lo, hi)
    return prob, res, multiple, lo, hi


def fit_profile(
    z_m, vx_m_s, *, theta_rad, H_m, R_m, d_m, omega_rad_s, k=1.0, xi=2.0, sem_m_s=None,
    z_min_m=None, z_max_m=None, repeats=None, n_boot=200, seed=0, lambda_min_m=None,
    g_m_s2=model.G_M_S2,
) -> ProfileFit:
    """Fit z_s and lambda of the velocity model to one profile, with k and xi fixed.

    Parameters
    ----------
    z_m, vx_m_s : array_like
        Heights above the wall (m) and mean downhill velocities v_x (m/s).
    theta_rad, H_m, R_m, d_m, omega_rad_s : float
        Mean surface angle (rad), bed height, drum radius, grain diameter (m), drum speed (rad/s).
    k, xi : float
        The "universal" constants, fixed here (k from :func:`fit_global_k`, xi = 2).
    sem_m_s : array_like, optional
        Standard errors of vx; when given the residuals are weighted by 1/sem.
    z_min_m, z_max_m : float, optional
        Fit only points with z_min <= z <= z_max.
    repeats : sequence of array_like, optional
        Per-repeat v_x arrays on the same z as ``z_m``; when two or more are given, a
        bootstrap over repeats (resampled with replacement, averaged, refitted) gives 95 %
        intervals. With few repeats every distinct resample is enumerated with its
        multinomial weight (an exact bootstrap) instead of ``n_boot`` random ones.
    n_boot : int
        Random bootstrap resamples (when enumeration would need more).
    seed : int
        Seed of the random bootstrap.
    lambda_min_m : float, optional
        Lower bound of lambda (default d/10); the upper bounds are z_s <= H, lambda <= H.
    g_m_s2 : float
        Gravity.

    Returns
    -------
    ProfileFit

    Raises
    ------
    InputError
        See :func:`validate_profile`.

    Notes
    -----
    Model: eq:shear_rate integrated from the wall
    (:func:`drumpiv.model.equations.velocity_profile`).
    Starts: the best three points of a 14 x 10 grid in (z_s/H, log lambda), each refined by
    bounded trust-region least squares with the analytic Jacobian; ``multiple_minima`` is set
    when a clearly different solution fits as well. Standard errors: sqrt(diag((J^T J)^-1)) x
    reduced chi^2 (as ``scipy.optimize.curve_fit`` with ``absolute_sigma=False``).
    """
    c = validate_profile(z_m, vx_m_s, theta_rad=theta_rad, H_m=H_m, R_m=R_m, d_m=d_m,
                         omega_rad_s=omega_rad_s, sem_m_s=sem_m_s, z_min_m=z_min_m,
                         z_max_m=z_max_m)
    geo = dict(theta_rad=theta_rad, H_m=H_m, R_m=R_m, d_m=d_m, omega_rad_s=omega_rad_s)
    prob, res, multiple, lo, hi = _fit_clean(c, **geo, k=k, xi=xi, g_m_s2=g_m_s2,
                                             lambda_min_m=lambda_min_m)
    fit = _build_fit(c, prob, res, multiple=multiple, lo=lo, hi=hi, **geo, g_m_s2=g_m_s2)
    if repeats is not None and len(repeats) >= 2:
        _bootstrap_repeats(fit, c, prob, res.x, lo, hi, repeats, z_m, n_boot, seed)
    elif repeats is not None:
        fit.notes.append("bootstrap skipped: fewer than two repeats")
    log.info("fit of %d points (k = %.3g, xi = %.3g): z_s = %.4g m, lambda = %.4g m, "
             "z0/H = %.3f, quality %s", fit.n_points, k, xi, fit.z_s_m, fit.lambda_m,
             fit.z0_over_H, fit.quality)
    return fit


def _weighted_quantiles(values, weights, qs):
    order = np.argsort(values)
    v, w = values[order], weights[order]
    cw = np.cumsum(w) - 0.5 * w
    cw /= w.sum()
    return [float(np.interp(q, cw, v)) for q in qs]


def _bootstrap_repeats(fit, c, prob, x_best, lo, hi, repeats, z_m, n_boot, seed):
    n_all = np.asarray(z_m).size
    reps = []
    for i, r in enumerate(repeats):
        r = np.asarray(r, float)
        if r.shape != (n_all,):
            raise InputError(f"repeat {i} has {r.size} values; the profile has {n_all} points")
        r = r[c.keep]
        if not np.all(np.isfinite(r)):
            raise InputError(f"repeat {i} contains NaN or inf in the fitted z range")
        reps.append(r)
    reps = np.array(reps)
    m = reps.shape[0]
    n_multisets = math.comb(2 * m - 1, m)
    if n_multisets <= n_boot:
        combos = list(itertools.combinations_with_replacement(range(m), m))
        weights = []
        for cmb in combos:
            counts = np.bincount(cmb, minlength=m)
            weights.append(math.factorial(m) / np.prod([math.factorial(int(q)) for q in counts]))
        weights = np.array(weights, float)
        exact = True
    else:
        rng = np.random.default_rng(seed)
        combos = [tuple(rng.integers(0, m, m)) for _ in range(n_boot)]
        weights = np.ones(len(combos))
        exact = False
    samples = []
    for cmb in combos:
        cb = _Clean(z=c.z, v=reps[list(cmb)].mean(axis=0), sem=c.sem, sigma=c.sigma, keep=c.keep)
        pb = _ProfileProblem(cb, **prob.geo, k=prob.fixed["k"], xi=prob.fixed["xi"])
        r = _local_fit(pb, x_best, lo, hi)
        samples.append(r.x)
    samples = np.array(samples)
    zs, lam = samples[:, 0], samples[:, 1]
    fit.z_s_ci_m = _weighted_quantiles(zs, weights, [0.025, 0.975])
    fit.lambda_ci_m = _weighted_quantiles(lam, weights, [0.025, 0.975])
    fit.z0_over_H_ci = _weighted_quantiles((zs + lam) / fit.H_m, weights, [0.025, 0.975])
    fit.lambda_over_H_ci = _weighted_quantiles(lam / fit.H_m, weights, [0.025, 0.975])
    fit.n_boot = len(combos)
    fit.bootstrap_exact = exact


# --------------------------------------------------------------------------------------------
# Free fit of all four parameters
# --------------------------------------------------------------------------------------------


def fit_profile_free(
    z_m, vx_m_s, *, theta_rad, H_m, R_m, d_m, omega_rad_s, sem_m_s=None, z_s_m=None, k0=1.0,
    xi0=2.0, k_bounds=(0.05, 200.0), xi_bounds=(0.5, 8.0), z_min_m=None, z_max_m=None,
    lambda_min_m=None, g_m_s2=model.G_M_S2,
) -> ProfileFit:
    """Fit k with the shape parameters free, to see how well the batch k and xi = 2 hold.

    The velocity model depends on (z_s, lambda, xi) only through z_0 = z_s + lambda and the
    width lambda/xi = sqrt(8) l of the tanh (its argument is (z - z_0) xi/lambda), so from a
    velocity profile alone xi is *exactly* degenerate with z_s: a four-parameter fit is
    singular. Hence:

    - without ``z_s_m``: fit (z_s, lambda, k) at xi = ``xi0`` - equivalently (z_0, l, k), which
      are identifiable; xi is reported as fixed.
    - with ``z_s_m`` (e.g. from the packing fraction, :func:`fit_packing_fraction`): fit
      (lambda, xi, k) with z_s fixed; this is the test of xi = 2.

    Parameters
    ----------
    z_m, vx_m_s, theta_rad, H_m, R_m, d_m, omega_rad_s, sem_m_s, z_min_m, z_max_m
        As in :func:`fit_profile`.
    z_s_m : float, optional
        A z_s known independently of the velocity profile.
    k0, xi0 : float
        Starting k; xi (fixed without ``z_s_m``, starting value with it).
    k_bounds, xi_bounds : tuple of float
        Bounds of k and xi.

    Returns
    -------
    ProfileFit
        ``free_params`` lists what was fitted; ``k_err`` (and ``xi_err``) are set. k trades off
        against lambda: read the errors and ``notes`` (correlations) before the values.
    """
    c = validate_profile(z_m, vx_m_s, theta_rad=theta_rad, H_m=H_m, R_m=R_m, d_m=d_m,
                         omega_rad_s=omega_rad_s, sem_m_s=sem_m_s, z_min_m=z_min_m,
                         z_max_m=z_max_m)
    geo = dict(theta_rad=theta_rad, H_m=H_m, R_m=R_m, d_m=d_m, omega_rad_s=omega_rad_s)
    lo2, hi2, lam_min = _bounds(H_m, d_m, lambda_min_m)
    # stage 1: (z_s, lambda, k) at xi0, started from a grid where the best k is linear (v_r ~ 1/k)
    lo = np.concatenate([lo2, [k_bounds[0]]])
    hi = np.concatenate([hi2, [k_bounds[1]]])
    prob = _ProfileProblem(c, **geo, k=k0, xi=xi0, g_m_s2=g_m_s2,
                           free=("z_s_m", "lambda_m", "k"))
    v_d = model.drum_velocity(c.z, omega_rad_s, R_m)
    c1 = model._prefactor(theta_rad, H_m, d_m, 1.0, g_m_s2)
    ZS, LAM = _start_grid(H_m, lam_min)
    B = _relative_integrals(c.z, H_m, ZS, LAM, xi0) * c1 / c.sigma[None, :]  # v_r at k = 1
    y = (c.v - v_d) / c.sigma
    inv_k = np.clip((B @ y) / np.maximum((B * B).sum(axis=1), 1e-300),
                    1 / k_bounds[1], 1 / k_bounds[0])
    cost = ((inv_k[:, None] * B - y[None, :]) ** 2).sum(axis=1)
    starts = [np.array([ZS[i], LAM[i], 1.0 / inv_k[i]]) for i in np.argsort(cost)[:3]]
    starts.append(np.array([0.5 * H_m, 0.2 * H_m, k0]))
    res, multiple = _multistart(prob, starts, lo, hi)
    notes = []
    if z_s_m is not None:
        if not 0.0 <= z_s_m <= H_m:
            raise InputError(f"z_s must lie within [0, H]; got {z_s_m}")
        zs1, lam1, k1 = res.x
        z0, width = zs1 + lam1, lam1 / xi0
        lam_s = max(z0 - z_s_m, lo2[1] * 1.01)
        xi_s = float(np.clip(lam_s / width, xi_bounds[0], xi_bounds[1]))
        lo = np.array([lo2[1], xi_bounds[0], k_bounds[0]])
        hi = np.array([hi2[1], xi_bounds[1], k_bounds[1]])
        prob = _ProfileProblem(c, **geo, k=k1, xi=xi_s, g_m_s2=g_m_s2, z_s_m=z_s_m,
                               free=("lambda_m", "xi", "k"))
        starts = [np.array([lam_s, xi_s, k1]), np.array([lam_s, xi0, k1])]
        res, multiple = _multistart(prob, starts, lo, hi)
        prob.free = ("lambda_m", "xi", "k")
    else:
        notes.append(f"xi fixed at {xi0:g}: from v_x(z) alone xi is exactly degenerate with z_s "
                     "(only z0 and lambda/xi enter); give z_s_m to fit xi")
    fit = _build_fit(c, prob, res, multiple=multiple, lo=lo, hi=hi, **geo, g_m_s2=g_m_s2)
    J = prob.jac(res.x)
    cov, _ = _covariance(J, res.cost, c.z.size, len(prob.free))
    sd = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
    corr = cov / np.outer(sd, sd)
    fit.notes.extend(notes)
    fit.notes.append(
        f"correlations ({', '.join(prob.free)}): "
        + np.array2string(corr, precision=2, suppress_small=True).replace("\n", "")
    )
    return fit


# --------------------------------------------------------------------------------------------
# Global k
# --------------------------------------------------------------------------------------------


@dataclass
class ProfileData:
    """One measured profile with its own geometry, for :func:`fit_global_k` (SI units)."""

    z_m: np.ndarray
    vx_m_s: np.ndarray
    sem_m_s: np.ndarray | None
    theta_rad: float
    H_m: float
    R_m: float
    d_m: float
    omega_rad_s: float
    label: str = ""


@dataclass
class GlobalKFit:
    """Result of :func:`fit_global_k`.

    ``k_ci`` is the interval where chi2(k) <= chi2_min (1 + F(conf; 1, N - P)/(N - P)) (a
    profile-likelihood F-test, N points, P = 2 n_profiles + 1 parameters); an end at the edge
    of ``k_grid`` means the data do not bound k on that side (``ci_open``).
    """

    k: float
    k_ci: list[float]
    confidence: float
    ci_open: list[bool]
    chi2_min: float
    chi2_threshold: float
    n_points: int
    n_params: int
    k_grid: np.ndarray
    chi2_curve: np.ndarray
    flatness: float
    well_constrained: bool
    xi: float
    fits: list[ProfileFit]
    labels: list[str]
    method: str = "profile likelihood, F-test threshold on the summed chi2"
    notes: list[str] = field(default_factory=list)

    @property
    def curve(self) -> pd.DataFrame:
        """The residual curve: columns ``k, chi2, delta_chi2_rel`` (relative rise over min)."""
        return pd.DataFrame({
            "k": self.k_grid, "chi2": self.chi2_curve,
            "delta_chi2_rel": self.chi2_curve / self.chi2_min - 1.0,
        })

    def to_dict(self) -> dict:
        """JSON-ready dictionary (for ``global_fit.json``)."""
        return {
            "k": self.k, "k_ci": self.k_ci, "confidence": self.confidence,
            "ci_open": self.ci_open, "method": self.method, "xi": self.xi,
            "chi2_min": self.chi2_min, "chi2_threshold": self.chi2_threshold,
            "n_points": self.n_points, "n_params": self.n_params, "flatness": self.flatness,
            "well_constrained": self.well_constrained, "notes": self.notes,
            "curve": {"k": self.k_grid.tolist(), "chi2": self.chi2_curve.tolist()},
            "profiles": [dict(label=lab, **f.to_dict())
                         for lab, f in zip(self.labels, self.fits, strict=True)],
        }


class _KProfile:
    """One profile of the global fit: cleaned data and its start grid."""

    def __init__(self, pd_: ProfileData, xi, g_m_s2):
        self.data = pd_
        self.geo = dict(theta_rad=pd_.theta_rad, H_m=pd_.H_m, R_m=pd_.R_m, d_m=pd_.d_m,
                        omega_rad_s=pd_.omega_rad_s)
        try:
            self.c = validate_profile(pd_.z_m, pd_.vx_m_s, sem_m_s=pd_.sem_m_s, **self.geo)
        except InputError as exc:
            raise InputError(f"profile {pd_.label or '?'}: {exc}") from None
        self.lo, self.hi, lam_min = _bounds(pd_.H_m, pd_.d_m, None)
        ZS, LAM = _start_grid(pd_.H_m, lam_min)
        self.grid = (ZS, LAM, _relative_integrals(self.c.z, pd_.H_m, ZS, LAM, xi))
        self.v_d = model.drum_velocity(self.c.z, pd_.omega_rad_s, pd_.R_m)
        self.xi, self.g = xi, g_m_s2
        self.sweep: dict[float, np.ndarray] = {}  # solutions at the k-grid points

    def cost(self, k, record=False):
        c_k = model._prefactor(self.geo["theta_rad"], self.geo["H_m"], self.geo["d_m"], k, self.g)
        starts = _best_grid(self.grid[2], self.grid[0], self.grid[1], self.c, self.v_d, c_k, 2)
        if self.sweep:
            # warm start from the nearest grid solution; only the sweep (in a fixed order)
            # records, so chi2(k) stays a deterministic function of k for the root finders
            near = min(self.sweep, key=lambda kk: abs(math.log(kk / k)))
            starts.append(self.sweep[near])
        prob = _ProfileProblem(self.c, **self.geo, k=k, xi=self.xi, g_m_s2=self.g)
        best = min((_local_fit(prob, s, self.lo, self.hi) for s in starts), key=lambda r: r.cost)
        if record:
            self.sweep[float(k)] = best.x
        return 2.0 * best.cost


def fit_global_k(
    profiles: Sequence[ProfileData], *, xi=2.0, k_grid=None, confidence=0.95,
    g_m_s2=model.G_M_S2,
) -> GlobalKFit:
    """Find the one k that minimises the summed residuals of many profiles (own z_s, lambda).

    Parameters
    ----------
    profiles : sequence of ProfileData
        The runs of a batch (each with its own theta, H, R, d, Omega).
    xi : float
        Fixed xi.
    k_grid : array_like, optional
        Values of k where the residual curve is computed (default 41 log-spaced values in
        [0.1, 100]); the minimum is then refined between grid points.
    confidence : float
        Confidence level of the interval.
    g_m_s2 : float
        Gravity.

    Returns
    -------
    GlobalKFit
        ``k``, ``k_ci``, the curve (``k_grid``, ``chi2_curve``), ``flatness`` (relative rise of
        chi2 from its minimum to the lower of its two ends: near 0 means k is not pinned),
        ``well_constrained`` and the per-profile fits at the best k.

    Notes
    -----
    chi2(k) = sum over profiles of min over (z_s, lambda) of the (weighted) squared residuals,
    as the paper fixes k ("minimising the sum of residuals for all fits"). Interval: the
    profile-likelihood F-test chi2(k) <= chi2_min (1 + F_{conf}(1, N - P)/(N - P)), valid
    whether or not the standard errors are absolute (with exact errors it is close to
    delta chi2 = chi2_{1, conf}).
    """
    if len(profiles) == 0:
        raise InputError("fit_global_k needs at least one profile")
    kps = [_KProfile(p, xi, g_m_s2) for p in profiles]
    grid = np.geomspace(0.1, 100.0, 41) if k_grid is None else np.sort(np.asarray(k_grid, float))
    if grid.size < 3 or np.any(grid <= 0):
        raise InputError("k_grid needs at least three positive values")

    def total(k):
        return float(sum(kp.cost(k) for kp in kps))

    curve = np.array([float(sum(kp.cost(k, record=True) for kp in kps)) for k in grid])
    i = int(np.argmin(curve))
    lo_i, hi_i = max(i - 1, 0), min(i + 1, grid.size - 1)
    if lo_i < hi_i and 0 < i < grid.size - 1:
        r = optimize.minimize_scalar(lambda lk: total(math.exp(lk)),
                                     bounds=(math.log(grid[lo_i]), math.log(grid[hi_i])),
                                     method="bounded", options={"xatol": 1e-4})
        k_best, chi2_min = math.exp(r.x), float(r.fun)
        if curve[i] < chi2_min:
            k_best, chi2_min = float(grid[i]), float(curve[i])
    else:
        k_best, chi2_min = float(grid[i]), float(curve[i])
    N = sum(kp.c.z.size for kp in kps)
    P = 2 * len(kps) + 1
    dof = max(N - P, 1)
    thr = chi2_min * (1.0 + _f_ppf(confidence, 1, dof) / dof)

    def crossing(a, b):
        return math.exp(optimize.brentq(lambda lk: total(math.exp(lk)) - thr, math.log(a),
                                        math.log(b), xtol=1e-4))

    above = curve > thr
    left = np.flatnonzero(above & (grid < k_best))
    right = np.flatnonzero(above & (grid > k_best))
    notes = []
    if left.size:
        k_lo, open_lo = crossing(grid[left[-1]], k_best), False
    else:
        k_lo, open_lo = float(grid[0]), True
    if right.size:
        k_hi, open_hi = crossing(k_best, grid[right[0]]), False
    else:
        k_hi, open_hi = float(grid[-1]), True
    flat = float(min(curve[0], curve[-1]) / chi2_min - 1.0)
    well = (not open_lo) and (not open_hi) and (k_hi / k_lo < 2.0)
    if open_lo or open_hi:
        side = " and ".join(s for s, o in (("lower", open_lo), ("upper", open_hi)) if o)
        notes.append("the residual curve does not rise above the threshold within k_grid on the "
                     f"{side} side: these data do not bound k there")
    if i in (0, grid.size - 1):
        notes.append("the minimum lies at the edge of k_grid; widen k_grid")
    if not well:
        notes.append(f"k is poorly pinned by these data: {confidence:.0%} interval "
                     f"[{k_lo:.3g}, {k_hi:.3g}]")
    fits = []
    for kp in kps:
        prob, res, multiple, lo, hi = _fit_clean(kp.c, **kp.geo, k=k_best, xi=xi, g_m_s2=g_m_s2,
                                                 grid=kp.grid)
        fits.append(_build_fit(kp.c, prob, res, multiple=multiple, lo=lo, hi=hi, **kp.geo,
                               g_m_s2=g_m_s2))
    return GlobalKFit(
        k=k_best, k_ci=[k_lo, k_hi], confidence=confidence, ci_open=[open_lo, open_hi],
        chi2_min=chi2_min, chi2_threshold=float(thr), n_points=N, n_params=P, k_grid=grid,
        chi2_curve=curve, flatness=flat, well_constrained=bool(well), xi=xi, fits=fits,
        labels=[p.label for p in profiles], notes=notes,
    )


# --------------------------------------------------------------------------------------------
# Packing fraction and DEM mode (Section III)
# --------------------------------------------------------------------------------------------


@dataclass
class PackingFit:
    """The three zones of phi(z) (Fig. fig_3, eq:phi_generic), from :func:`fit_packing_fraction`.

    phi = phi_s below z_s (the solid bed), a line from phi_s at z_s to phi_c at z_c (the liquid
    zone), and above z_c the collisional layer where phi "diverges": a steeper line up to
    ``z_top_m`` (``slope_top_per_m``), then layers left to the divergence and not modelled.
    Layers below ``z_wall_m`` (phi lowered by the wall, 1-2 d) are not modelled either.

    Attributes
    ----------
    phi_s, phi_c : float
        Packing fraction of the solid bed and at z_c.
    z_s_m, z_c_m : float
        The break points: start of the linear decline, start of the divergence (m).
    slope_liquid_per_m, slope_top_per_m : float
        Slopes dphi/dz between z_s and z_c and above z_c (1/m).
    rmse : float
        RMS residual of the modelled layers (unweighted).
    n_points : int
        Layers in the fitted range.
    z_wall_m, z_top_m : float
        Lowest and highest modelled layers; the layers below and above are the wall's and the
        divergence's.
    n_wall_excluded, n_top_excluded : int
        How many layers were left to the wall and to the divergence.
    sigma_phi : float
        Noise of phi at unit weight used to price a layer left out (see the Notes of
        :func:`fit_packing_fraction`).
    """

    phi_s: float
    phi_c: float
    z_s_m: float
    z_c_m: float
    slope_liquid_per_m: float
    slope_top_per_m: float
    rmse: float
    n_points: int
    z_wall_m: float = float("nan")
    z_top_m: float = float("nan")
    n_wall_excluded: int = 0
    n_top_excluded: int = 0
    sigma_phi: float = float("nan")

    def predict(self, z_m):
        """phi(z) of the three modelled pieces (meaningful between z_wall_m and z_top_m)."""
        z = np.asarray(z_m, float)
        return _packing_basis(z, self.z_s_m, self.z_c_m) @ np.array(
            [self.phi_s, self.slope_liquid_per_m, self.slope_top_per_m])

    def phi_at(self, z_m):
        """phi on the liquid line of eq:phi_generic (continued beyond z_c), e.g. phi_0 = phi(z0)."""
        return float(self.phi_s + self.slope_liquid_per_m * max(float(z_m) - self.z_s_m, 0.0))

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _packing_basis(z, z_s, z_c):
    return np.column_stack([
        np.ones_like(z), np.clip(z - z_s, 0.0, max(z_c - z_s, 0.0)), np.maximum(z - z_c, 0.0),
    ])


def _robust_sigma(r):
    r = np.asarray(r, float)
    if r.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


# A layer left to the wall or to the divergence costs this much chi2 (a 3-sigma residual): a
# layer the pieces fit within 3 sigma is kept, one they miss by more is the wall's or the top's.
PACKING_EXCLUSION_CHI2 = 9.0


def _solve_sym3(G, h):
    """Solve many symmetric 3x3 systems G c = h at once (closed form; G[..., 6] = the upper
    triangle g00, g01, g02, g11, g12, g22). Far faster than a batched LAPACK call for 3x3."""
    a, b, c, d, e, f = (G[..., k] for k in range(6))
    A0, A1, A2 = d * f - e * e, c * e - b * f, b * e - c * d
    B1, B2, C2 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * A0 + b * A1 + c * A2
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        h0, h1, h2 = h[..., 0], h[..., 1], h[..., 2]
        return np.stack([(A0 * h0 + A1 * h1 + A2 * h2) * inv,
                         (A1 * h0 + B1 * h1 + B2 * h2) * inv,
                         (A2 * h0 + B2 * h1 + C2 * h2) * inv], axis=-1)


_SYM3 = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _packing_grid(x, p, w, sigma, n_wall_max, n_top_max, penalty):
    """Exhaustive search of (wall cut, z_s, z_c, top cut) for the three-zone phi(z).

    Break points at the layer centres ``x`` (sorted, scaled to [0, 1]); for each z_s the
    weighted normal equations of every (z_c, window) come from prefix sums over the layers,
    so the whole search is a few array operations per z_s. Returns ``(cost, (a, b, i, j,
    coef))``: the layers ``x[a:b]`` are modelled, ``z_s = x[i]``, ``z_c = x[j]``.
    """
    n = x.size
    A = np.arange(0, n_wall_max + 1)
    Bc = np.arange(n - n_top_max, n + 1)
    q = np.concatenate([[0.0], np.cumsum(w * p * p)])
    q_win = q[Bc][None, :] - q[A][:, None]
    n_out = A[:, None] + (n - Bc)[None, :]
    best = (np.inf, None)
    # the divergence is the thin top of the bed (the paper's Fig. fig_3): z_c is among the top
    # n_top_max layers, else a free steeper line takes over a decline that steepens
    j_min = n - n_top_max - 1
    for i in range(1, n - 1):
        j = np.arange(max(i + 1, j_min), n)
        if j.size == 0:
            continue
        xs, xc = x[i], x[j]
        B = (np.ones((j.size, n)), np.clip(x[None, :] - xs, 0.0, (xc - xs)[:, None]),
             np.maximum(x[None, :] - xc[:, None], 0.0))
        # a tiny ridge keeps the system solvable when the top piece holds no layer
        G = np.stack([np.cumsum(w * B[u] * B[v], axis=1) + (1e-10 if u == v else 0.0)
                      for u, v in _SYM3], axis=-1)
        h = np.stack([np.cumsum(w * p * B[u], axis=1) for u in range(3)], axis=-1)
        G = np.concatenate([np.zeros((j.size, 1, 6)), G], axis=1)
        h = np.concatenate([np.zeros((j.size, 1, 3)), h], axis=1)
        Gw = G[:, Bc][:, None] - G[:, A][:, :, None]  # (nj, nA, nB, 6)
        hw = h[:, Bc][:, None] - h[:, A][:, :, None]
        coef = _solve_sym3(Gw, hw)
        sse = q_win[None] - np.einsum("...i,...i->...", coef, hw)
        cost = sse / sigma**2 + penalty * n_out[None]
        # the solid piece holds >= 2 modelled layers (a <= i - 1), z_c lies inside the window
        # (j < b), and phi declines in the liquid zone
        bad = (A[None, :, None] > i - 1) | (j[:, None, None] >= Bc[None, None, :])
        bad |= ~(coef[..., 1] < 0.0)
        # above z_c phi falls at least as fast as in the liquid zone (where that piece holds
        # two layers or more: with fewer its slope is not measured)
        bad |= ((Bc[None, None, :] - j[:, None, None] - 1) >= 2) & (coef[..., 2] > coef[..., 1])
        cost = np.where(bad | ~np.isfinite(cost), np.inf, cost)
        k = np.unravel_index(int(np.argmin(cost)), cost.shape)
        if cost[k] < best[0]:
            best = (float(cost[k]), (int(A[k[1]]), int(Bc[k[2]]), i, int(j[k[0]]), coef[k]))
    return best


def fit_packing_fraction(z_m, phi, *, z_min_m=None, z_max_m=None, weights=None,
                         max_wall_fraction=0.15, max_top_fraction=0.35,
                         exclusion_chi2=PACKING_EXCLUSION_CHI2) -> PackingFit:
    """Find z_s, z_c, phi_s and phi_c of a packing-fraction profile (the paper's three zones).

    Parameters
    ----------
    z_m, phi : array_like
        Heights above the wall (m) and packing fractions (one value per layer).
    z_min_m, z_max_m : float, optional
        Fit range (e.g. above the wall's highest point across Sigma, below H).
    weights : array_like, optional
        Per-layer weights, e.g. the number of grains averaged (the variance of a layer's phi
        goes as 1/n: the dilute top layers hold few grains).
    max_wall_fraction, max_top_fraction : float
        At most these fractions of the layers may be left to the wall, and be above z_c (the
        divergence: its steeper line and the layers left out).
    exclusion_chi2 : float
        chi2 price of a layer left out (default 9: a 3-sigma miss).

    Returns
    -------
    PackingFit

    Notes
    -----
    Model of Fig. fig_3 / eq:phi_generic: phi = phi_s for z <= z_s, linear down to phi_c at
    z_c, and above z_c the collisional layer where phi "diverges". The divergence is not a
    straight line (phi falls from ~0.8 to ~0 over a few layers, bending), so it is modelled by
    a steeper line only as far as that line fits, and the layers above are left out; so are
    the wall's layers at the bottom. Each layer left out costs ``exclusion_chi2`` against the
    chi2 of the modelled ones (noise ``sigma_phi`` from the second differences of the deep
    layers, then from the fit's residuals), so a layer is modelled when the pieces fit it
    within about 3 sigma. Without this, a least-squares fit of three lines over the whole
    range spends its break points on the bends of the divergence (whose misfit, on a drop of
    ~0.8, dwarfs that of a decline of ~0.05) and puts z_s near the top.

    The search is exhaustive over (wall cut, z_s, z_c, top cut) on the layer centres, then
    z_s, z_c and the three values are refined by bounded least squares with the cuts kept.
    """
    z = _as_1d("z", z_m)
    ph = _as_1d("phi", phi)
    if z.shape != ph.shape:
        raise InputError(f"z and phi have different lengths ({z.size} and {ph.size})")
    w = np.ones_like(z) if weights is None else _as_1d("weights", weights)
    if w.shape != z.shape:
        raise InputError("weights must have the same length as z")
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(ph))):
        raise InputError("the packing-fraction profile contains NaN or inf")
    sel = np.isfinite(w) & (w > 0)
    if z_min_m is not None:
        sel &= z >= z_min_m
    if z_max_m is not None:
        sel &= z <= z_max_m
    z, ph, w = z[sel], ph[sel], w[sel]
    if z.size < MIN_POINTS:
        raise InputError(f"too few points in the packing-fraction profile: {z.size}")
    o = np.argsort(z)
    z, ph, w = z[o], ph[o], w[o] / np.median(w[o])
    zlo, zhi = float(z[0]), float(z[-1])
    span = zhi - zlo
    x = (z - zlo) / span
    n = z.size
    n_wall_max = int(max_wall_fraction * n)
    n_top_max = int(max_top_fraction * n)
    # noise at unit weight, first from the second differences of the lower part (the bed and
    # the decline: a piecewise line has d2 = 0 but at its breaks; var(d2) = 6 sigma^2)
    low = slice(n_wall_max, max(n_wall_max + 5, int(0.7 * n)))
    d2 = np.diff(ph[low] * np.sqrt(w[low]), 2)
    sigma = max(_robust_sigma(d2) / math.sqrt(6.0), 1e-4)
    for _ in range(3):
        cost, (a, b, i, j, coef) = _packing_grid(x, ph, w, sigma, n_wall_max, n_top_max,
                                                 exclusion_chi2)
        if not np.isfinite(cost):
            raise InputError("no declining liquid zone found in the packing-fraction profile")
        r = (_packing_basis(x[a:b], x[i], x[j]) @ coef - ph[a:b]) * np.sqrt(w[a:b])
        # the fit's own residuals say the noise (systematic wiggles included); re-price the
        # layers left out when that differs much from the first estimate
        s_new = max(_robust_sigma(r) * math.sqrt(r.size / max(r.size - 5, 1)), 1e-4)
        if abs(s_new / sigma - 1.0) < 0.25:
            break
        sigma = s_new
    xa, xb = x[a:b], ph[a:b]
    sw = np.sqrt(w[a:b])

    def resid(v):
        xs, dxc, phs, s1, s2 = v
        return (_packing_basis(xa, xs, xs + dxc) @ np.array([phs, s1, s2]) - xb) * sw

    v0 = np.array([x[i], x[j] - x[i], *coef])
    lo = np.array([xa[0], 1e-6, -np.inf, -np.inf, -np.inf])
    hi = np.array([xa[-1], 1.0, np.inf, np.inf, np.inf])
    r = optimize.least_squares(resid, np.clip(v0, lo, hi), bounds=(lo, hi),
                               x_scale=[0.05, 0.05, 0.01, 0.01, 0.1])
    v = r.x if (r.success and 2 * r.cost <= float(np.sum(resid(v0) ** 2))
                and r.x[0] + r.x[1] <= xa[-1] and r.x[3] < 0) else v0
    xs, dxc, phs, s1, s2 = v
    xc = min(xs + dxc, float(xa[-1]))
    res = _packing_basis(xa, xs, xc) @ np.array([phs, s1, s2]) - xb
    return PackingFit(
        phi_s=float(phs), phi_c=float(phs + s1 * (xc - xs)), z_s_m=float(zlo + xs * span),
        z_c_m=float(zlo + xc * span), slope_liquid_per_m=float(s1 / span),
        slope_top_per_m=float(s2 / span), rmse=float(np.sqrt(np.mean(res**2))),
        n_points=int(n), z_wall_m=float(z[a]), z_top_m=float(z[b - 1]),
        n_wall_excluded=int(a), n_top_excluded=int(n - b), sigma_phi=float(sigma),
    )


@dataclass
class DemFit:
    """Result of :func:`fit_dem_mode`: xi and lambda (and k if asked) with z_s fixed from phi(z).

    ``rmse_fluidity`` is the RMS of F(phi(z)) - f(z) over the ``n_fluidity`` layers of
    ``fluidity_zone`` (see :func:`fluidity_layers`).
    """

    xi: float
    lambda_m: float
    z_s_m: float
    z0_m: float
    l_m: float
    lambda_over_H: float
    z0_over_H: float
    k: float
    xi_err: float
    lambda_err_m: float
    k_err: float | None
    k_fitted: bool
    phi_s: float
    phi_0: float
    rmse_m_s: float
    rmse_fluidity: float
    r2: float
    n_points: int
    at_bound_params: list[str]
    velocity_fit: ProfileFit = field(repr=False)
    packing: PackingFit | None = None
    n_fluidity: int = 0
    fluidity_zone: str = "liquid"

    def predict(self, z_m):
        """The fitted model's v_x at heights ``z_m`` (m/s)."""
        return self.velocity_fit.predict(z_m)

    def fluidity_check(self, z_m, phi):
        """Table z, phi, f(z) (eq:orig_f) and F(phi(z)) (eq:Fphi) at the fitted xi, lambda."""
        z = np.asarray(z_m, float)
        f = model.fluidity(z, z0_m=self.z0_m, l_m=self.l_m)
        F = model.fluidity_of_phi(np.asarray(phi, float), phi_s=self.phi_s, phi_0=self.phi_0,
                                  xi=self.xi)
        return pd.DataFrame({"z_m": z, "phi": phi, "f": f, "F_phi": F})

    def to_dict(self) -> dict:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__
               if k not in ("velocity_fit", "packing")}
        out["packing"] = self.packing.to_dict() if self.packing is not None else None
        return out


FLUIDITY_ZONES = ("liquid", "modelled", "all")


def fluidity_layers(z_m, packing: PackingFit, zone: str = "liquid") -> np.ndarray:
    """Which layers carry the fluidity residual F(phi(z)) - f(z) (eq:Fphi against eq:orig_f).

    Parameters
    ----------
    z_m : array_like
        Layer heights (m).
    packing : PackingFit
        The three-zone fit of phi(z) (Fig. fig_3, eq:phi_generic).
    zone : {"liquid", "modelled", "all"}
        ``"liquid"`` (default): z_s <= z <= z_c of the packing fit (within its modelled range
        z_wall..z_top), the zone where phi declines linearly, eq:phi_generic holds and so
        F(phi(z)) = f(z) (eq:Fphi is eq:orig_f with eq:phi_generic substituted). ``"modelled"``:
        z_wall <= z <= z_top, also the flat bed (phi = phi_s, where F(phi_s) = f(z_s) while
        f(z) keeps rising towards 1) and the steeper line above z_c. ``"all"``: every layer,
        the wall's and the divergence's included (the behaviour before this option).

    Returns
    -------
    numpy.ndarray of bool
        The mask over ``z_m``.

    Notes
    -----
    Eq:Fphi is derived by substituting eq:phi_generic (the liquid line) into eq:orig_f, so the
    identity F(phi(z)) = f(z) is the paper's only where phi follows that line. On the wall's
    layers (phi lowered, 1-2 d), in the divergence above z_c (phi falls to ~0, F -> 0 long
    before f does) and in the flat bed the residual measures the departure of phi from the
    line, not the fluidity; applied there at the default weight it biased the batch k of three
    drawn runs (k = 10) to 8.55 (xi fitted) and 9.05 (xi = 2), intervals excluding 10.
    """
    z = np.asarray(z_m, float)
    if zone == "all":
        return np.ones(z.shape, bool)
    if zone not in FLUIDITY_ZONES:
        raise InputError(f"fluidity_zone must be one of {FLUIDITY_ZONES}; got {zone!r}")
    lo, hi = packing.z_wall_m, packing.z_top_m
    lo = -np.inf if not np.isfinite(lo) else lo
    hi = np.inf if not np.isfinite(hi) else hi
    if zone == "liquid":
        lo, hi = max(lo, packing.z_s_m), min(hi, packing.z_c_m)
    # the break points sit on layer centres: a rounding slack keeps those layers in
    tol = 1e-9 * (1.0 + float(np.max(np.abs(z)))) if z.size else 0.0
    return (z >= lo - tol) & (z <= hi + tol)


class _DemProblem:
    """The residuals of the Section III fit of one run, z_s fixed: eq:shear_rate and eq:Fphi.

    ``resid(xi, lambda, k)`` stacks (v_model - v)/sigma_v (eq:shear_rate integrated) on every
    layer and (F(phi(z)) - f(z))/sigma_f (eq:Fphi against eq:orig_f, z_0 = z_s + lambda, l =
    lambda/(xi sqrt 8)) on the layers of ``fluidity_zone`` (``self.fl``), see
    :func:`fluidity_layers`.
    """

    def __init__(self, z_m, vx_m_s, phi, *, z_s_m, theta_rad, H_m, R_m, d_m, omega_rad_s,
                 sem_m_s=None, packing=None, phi_s=None, velocity_sigma_m_s=None,
                 fluidity_sigma=0.02, fluidity_zone="liquid", phi_noise=True, z_min_m=None,
                 z_max_m=None, g_m_s2=model.G_M_S2):
        self.geo = dict(theta_rad=theta_rad, H_m=H_m, R_m=R_m, d_m=d_m,
                        omega_rad_s=omega_rad_s)
        c = validate_profile(z_m, vx_m_s, sem_m_s=sem_m_s, z_min_m=z_min_m, z_max_m=z_max_m,
                             **self.geo)
        ph_all = _as_1d("phi", phi)
        if ph_all.shape != np.asarray(z_m).shape:
            raise InputError("phi must have the same length as z")
        ph = ph_all[c.keep]
        if not np.all(np.isfinite(ph)):
            raise InputError("phi contains NaN or inf in the fitted range")
        if z_s_m is None or not 0.0 <= z_s_m <= H_m:
            raise InputError(f"z_s must lie within [0, H]; got {z_s_m}")
        if packing is None:
            packing = fit_packing_fraction(c.z, ph)
        self.c, self.ph, self.packing, self.z_s = c, ph, packing, float(z_s_m)
        self.fl = fluidity_layers(c.z, packing, fluidity_zone)
        self.fluidity_zone = fluidity_zone
        self.phi_s_given = phi_s is not None
        self.phs = packing.phi_s if phi_s is None else float(phi_s)
        vr = c.v - model.drum_velocity(c.z, omega_rad_s, R_m)
        if c.sem is not None:
            self.sig_v = c.sem
        else:
            sv = velocity_sigma_m_s if velocity_sigma_m_s is not None else 0.01 * float(np.ptp(vr))
            self.sig_v = np.full_like(c.v, max(sv, 1e-300))
        self.sig_f = float(fluidity_sigma)
        # noise of one layer's phi (the packing fit's, at its median weight), carried through
        # eq:Fphi into the scale of the fluidity residual (see fluidity_diff)
        sp = packing.sigma_phi
        self.sig_phi = float(sp) if phi_noise and np.isfinite(sp) and sp > 0 else 0.0
        self.g = g_m_s2
        self.lam_min = d_m / 10.0
        self.lam_max = max(H_m - z_s_m, 2 * self.lam_min) * 2.0

    def phi0_of(self, lam):
        # phi_0 = phi(z_0) on the liquid line of eq:phi_generic
        if not self.phi_s_given:
            return self.packing.phi_at(self.z_s + lam)
        return self.phs + self.packing.slope_liquid_per_m * lam

    def resid(self, xi, lam, k):
        v = model.velocity_profile(self.c.z, **self.geo, k=k, xi=xi, z_s_m=self.z_s,
                                   lambda_m=lam, g_m_s2=self.g)
        dF, sig = self.fluidity_diff(xi, lam)
        return np.concatenate([(v - self.c.v) / self.sig_v, dF / sig])

    def fluidity_diff(self, xi, lam):
        """F(phi(z)) - f(z) on the fluidity layers, and its scale per layer.

        The scale is sqrt(sigma_f^2 + (dF/dphi sigma_phi)^2). With phi_0 read from the liquid
        line, F(phi(z)) - f(z) ~ dF/dphi (phi(z) - line(z)) there: the noise of phi, amplified
        by dF/dphi = xi sech^2(.) / (2 (phi_s - phi_0)). At a fixed sigma_f that noise term
        shrinks as xi/lambda does, and pulled lambda up and k down (k = 9.56 [9.31, 9.80] on
        the three drawn runs of tests/test_dem_zs.py, k = 10 drawn); scaled by its own noise
        it no longer favours any (xi, lambda).
        """
        phi0 = self.phi0_of(lam)
        den = self.phs - phi0
        if abs(den) < 1e-9:
            den = math.copysign(1e-9, den if den != 0 else 1.0)
        u = np.tanh(xi * (phi0 - self.ph[self.fl]) / den)
        F = 0.5 * (1.0 - u)  # eq:Fphi
        f = model.fluidity(self.c.z[self.fl], z0_m=self.z_s + lam,
                           l_m=model.l_from(lam, xi))  # eq:orig_f
        dF_dphi = 0.5 * (1.0 - u**2) * xi / abs(den)
        return F - f, np.sqrt(self.sig_f**2 + (dF_dphi * self.sig_phi) ** 2)


def fit_dem_mode(
    z_m, vx_m_s, phi, *, z_s_m, theta_rad, H_m, R_m, d_m, omega_rad_s, k=None, xi=None,
    sem_m_s=None, packing: PackingFit | None = None, phi_s=None, velocity_sigma_m_s=None,
    fluidity_sigma=0.02, fluidity_zone="liquid", phi_noise=True, xi_bounds=(0.5, 8.0),
    k_bounds=(0.05, 200.0), z_min_m=None, z_max_m=None, g_m_s2=model.G_M_S2,
) -> DemFit:
    """Section III fit: z_s fixed from phi(z); xi and lambda from v_x(z) and F(phi(z)) ~ f(z).

    Parameters
    ----------
    z_m, vx_m_s, phi : array_like
        Heights (m), downhill velocities (m/s) and packing fractions on the same z.
    z_s_m : float
        Fixed z_s, e.g. from :func:`fit_packing_fraction`.
    theta_rad, H_m, R_m, d_m, omega_rad_s : float
        Geometry and drum speed.
    k : float, optional
        The batch k (k = 10 in the paper's 2D simulations; :func:`fit_global_k_dem` finds it
        over several runs). None fits k too (with z_s fixed, (lambda, xi, k) are
        identifiable from one profile, if loosely).
    xi : float, optional
        Fix xi (the paper finds xi = 2 for all its runs); None fits it.
    sem_m_s : array_like, optional
        Standard errors of vx.
    packing : PackingFit, optional
        Piecewise fit of phi(z); phi_s and phi_0 = phi(z_0) are read from its liquid line
        (smooth in lambda). Fitted here when not given.
    phi_s : float, optional
        Overrides the packing fit's phi_s.
    velocity_sigma_m_s : float, optional
        Scale of the velocity residuals when ``sem_m_s`` is not given (default 1 % of the
        range of the relative velocity).
    fluidity_sigma : float
        Floor of the scale of the fluidity residuals F(phi(z)) - f(z) (eq:Fphi against
        eq:orig_f).
    fluidity_zone : {"liquid", "modelled", "all"}
        Layers that carry the fluidity residuals (:func:`fluidity_layers`). Default
        ``"liquid"``: z_s <= z <= z_c of the three-zone phi fit, where eq:phi_generic holds and
        eq:Fphi is the paper's; not the wall's layers, the divergence above z_c or the flat
        bed.
    phi_noise : bool
        Add the noise of phi carried through eq:Fphi, dF/dphi ``packing.sigma_phi``, in
        quadrature to ``fluidity_sigma`` (default True). False is the fixed scale of before.
    xi_bounds, k_bounds : tuple of float
        Bounds of xi and k.

    Returns
    -------
    DemFit

    Notes
    -----
    Residuals: (v_model - v)/sigma_v (eq:shear_rate integrated) on every layer, stacked with
    (F(phi(z)) - f(z))/sigma_F (eq:Fphi against eq:orig_f with z_0 = z_s + lambda and
    l = lambda/(xi sqrt 8)) on the layers of ``fluidity_zone``, sigma_F^2 = fluidity_sigma^2
    + (dF/dphi sigma_phi)^2. Eq:Fphi is eq:orig_f with eq:phi_generic substituted, so it is
    the paper's only between z_s and z_c; there, with phi_0 read from the same liquid line,
    F(phi(z)) = f(z) for any (xi, lambda) up to the noise of phi: the fluidity term checks
    the fit (``rmse_fluidity``) more than it pins it, and the velocity term carries most of
    the information on xi (it fixes z_0 and lambda/xi, hence lambda = z_0 - z_s and xi).
    Outside that zone F(phi(z)) - f(z) measures how phi leaves the line (the wall's layers,
    the divergence, the flat bed where F(phi_s) = f(z_s) while f keeps rising), and it
    biased k (see :func:`fluidity_layers`).
    """
    prob = _DemProblem(z_m, vx_m_s, phi, z_s_m=z_s_m, theta_rad=theta_rad, H_m=H_m, R_m=R_m,
                       d_m=d_m, omega_rad_s=omega_rad_s, sem_m_s=sem_m_s, packing=packing,
                       phi_s=phi_s, velocity_sigma_m_s=velocity_sigma_m_s,
                       fluidity_sigma=fluidity_sigma, fluidity_zone=fluidity_zone,
                       phi_noise=phi_noise, z_min_m=z_min_m, z_max_m=z_max_m, g_m_s2=g_m_s2)
    c, geo = prob.c, prob.geo
    fit_k, fit_xi = k is None, xi is None
    # the free parameters, in order: xi (unless fixed), lambda, k (unless given)
    names = (["xi"] if fit_xi else []) + ["lambda_m"] + (["k"] if fit_k else [])
    lo = np.array(([xi_bounds[0]] if fit_xi else []) + [prob.lam_min]
                  + ([k_bounds[0]] if fit_k else []))
    hi = np.array(([xi_bounds[1]] if fit_xi else []) + [prob.lam_max]
                  + ([k_bounds[1]] if fit_k else []))

    def unpack(x):
        x = list(x)
        xi_v = x.pop(0) if fit_xi else float(xi)
        lam = x.pop(0)
        return xi_v, lam, (x.pop(0) if fit_k else float(k))

    def resid(x):
        return prob.resid(*unpack(x))

    span = H_m - z_s_m
    starts = [[xi0, lf * span + prob.lam_min] for xi0 in (1.5, 2.0, 3.0, 4.5)
              for lf in (0.05, 0.15, 0.4)]
    if not fit_xi:
        starts = [[lf * span + prob.lam_min] for lf in (0.05, 0.15, 0.4)]
    if fit_k:
        # a velocity-only start: (lambda, xi, k) with z_s fixed, as in fit_profile_free
        free = fit_profile_free(c.z, c.v, **geo, sem_m_s=c.sem, z_s_m=z_s_m, k_bounds=k_bounds,
                                xi_bounds=xi_bounds, xi0=2.0 if fit_xi else float(xi),
                                g_m_s2=g_m_s2)
        first = ([free.xi] if fit_xi else []) + [free.lambda_m, free.k]
        starts = [first] + [s_ + [free.k] for s_ in starts[::3 if fit_xi else 1]]
    best = None
    for x0 in starts:
        x0 = np.clip(x0, lo + 1e-6 * (hi - lo), hi - 1e-6 * (hi - lo))
        r = optimize.least_squares(resid, x0, bounds=(lo, hi), x_scale=hi - lo,
                                   xtol=1e-10, ftol=1e-12)
        if best is None or r.cost < best.cost:
            best = r
    return _dem_fit_result(prob, best, unpack, names, lo, hi, fit_k=fit_k)


def _dem_fit_result(prob, best, unpack, names, lo, hi, *, fit_k):
    """The DemFit of a solved _DemProblem (errors from the Jacobian; the velocity fit object)."""
    c, geo, g = prob.c, prob.geo, prob.g
    xi, lam, k_val = (float(v) for v in unpack(best.x))
    cov, _ = _covariance(best.jac, best.cost, best.fun.size, best.x.size)
    err = dict(zip(names, np.sqrt(np.clip(np.diag(cov), 0, None)), strict=True))
    v = model.velocity_profile(c.z, **geo, k=k_val, xi=xi, z_s_m=prob.z_s, lambda_m=lam,
                               g_m_s2=g)
    rmse, r2, _, _ = _stats(c, v, best.x.size)
    n = c.z.size
    rf = prob.fluidity_diff(xi, lam)[0]
    rmse_f = float(np.sqrt(np.mean(rf**2))) if rf.size else float("nan")
    vprob = _ProfileProblem(c, **geo, k=k_val, xi=xi, g_m_s2=g)
    lo_v, hi_v, _ = _bounds(geo["H_m"], geo["d_m"], None)
    x_v = np.clip(np.array([prob.z_s, lam]), lo_v, hi_v)
    res_v = optimize.OptimizeResult(x=x_v, cost=0.5 * float(np.sum(vprob.fun(x_v) ** 2)))
    vfit = _build_fit(c, vprob, res_v, multiple=False, lo=lo_v, hi=hi_v, **geo, g_m_s2=g)
    d = model.derived_quantities(z_s_m=prob.z_s, lambda_m=lam, xi=xi, H_m=geo["H_m"])
    return DemFit(
        xi=xi, lambda_m=lam, z_s_m=prob.z_s, z0_m=d["z0_m"], l_m=d["l_m"],
        lambda_over_H=d["lambda_over_H"], z0_over_H=d["z0_over_H"], k=k_val,
        xi_err=float(err.get("xi", 0.0)), lambda_err_m=float(err["lambda_m"]),
        k_err=float(err["k"]) if fit_k else None, k_fitted=fit_k, phi_s=float(prob.phs),
        phi_0=float(prob.phi0_of(lam)), rmse_m_s=rmse, rmse_fluidity=rmse_f, r2=r2, n_points=n,
        at_bound_params=_at_bound(best.x, lo, hi, names), velocity_fit=vfit,
        packing=prob.packing, n_fluidity=int(rf.size), fluidity_zone=prob.fluidity_zone,
    )


@dataclass
class DemRunData:
    """One DEM run for :func:`fit_global_k_dem`: its profiles in Sigma, z_s and geometry (SI)."""

    z_m: np.ndarray
    vx_m_s: np.ndarray
    phi: np.ndarray
    z_s_m: float
    theta_rad: float
    H_m: float
    R_m: float
    d_m: float
    omega_rad_s: float
    sem_m_s: np.ndarray | None = None
    packing: PackingFit | None = None
    label: str = ""


@dataclass
class DemGlobalKFit:
    """Result of :func:`fit_global_k_dem`: one k over DEM runs, each with its own xi, lambda.

    ``k_ci`` is the interval where chi2(k) <= chi2_min (1 + F(conf; 1, N - P)/(N - P)) (the
    profile-likelihood F-test of :class:`GlobalKFit`); an end at the edge of ``k_grid`` means
    the data do not bound k on that side (``ci_open``). ``xi_fixed`` is the fixed xi, or None
    when xi was fitted per run.
    """

    k: float
    k_ci: list[float]
    confidence: float
    ci_open: list[bool]
    chi2_min: float
    chi2_threshold: float
    n_points: int
    n_params: int
    k_grid: np.ndarray
    chi2_curve: np.ndarray
    well_constrained: bool
    xi_fixed: float | None
    fits: list[DemFit]
    labels: list[str]
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        """JSON-ready dictionary."""
        return {
            "k": self.k, "k_ci": self.k_ci, "confidence": self.confidence,
            "ci_open": self.ci_open, "chi2_min": self.chi2_min,
            "chi2_threshold": self.chi2_threshold, "n_points": self.n_points,
            "n_params": self.n_params, "well_constrained": self.well_constrained,
            "xi_fixed": self.xi_fixed, "notes": self.notes,
            "curve": {"k": self.k_grid.tolist(), "chi2": self.chi2_curve.tolist()},
            "runs": [dict(label=lab, **f.to_dict())
                     for lab, f in zip(self.labels, self.fits, strict=True)],
        }


def fit_global_k_dem(
    runs: Sequence[DemRunData], *, xi=None, k_grid=None, confidence=0.95, fluidity_sigma=0.02,
    fluidity_zone="liquid", phi_noise=True, xi_bounds=(0.5, 8.0), g_m_s2=model.G_M_S2,
) -> DemGlobalKFit:
    """One k over several DEM runs, as the paper's Section III: k first, then xi and lambda.

    Parameters
    ----------
    runs : sequence of DemRunData
        The runs (each with its z_s from phi(z), its geometry and drum speed).
    xi : float, optional
        Fix xi in every run (the paper finds xi = 2); None fits xi per run.
    k_grid : array_like, optional
        k values of the residual curve (default 31 log-spaced in [0.3, 300]); the minimum is
        then refined between grid points.
    confidence : float
        Confidence level of the interval on k.
    fluidity_sigma, fluidity_zone, phi_noise, xi_bounds, g_m_s2
        As in :func:`fit_dem_mode`: by default the fluidity residuals are taken on
        z_s <= z <= z_c of each run's three-zone phi fit (eq:phi_generic, where eq:Fphi holds),
        scaled by the noise of phi carried through eq:Fphi.

    Returns
    -------
    DemGlobalKFit
        ``k``, ``k_ci``, the residual curve and each run's :class:`DemFit` at that k.

    Notes
    -----
    chi2(k) = sum over runs of min over (xi, lambda) (or lambda, xi fixed) of the residuals
    of :func:`fit_dem_mode` with z_s fixed: eq:shear_rate on v_x(z) and eq:Fphi against
    eq:orig_f on the fluidity ("fitting the universal constant k by minimizing the sum of
    residuals for all the fits", then xi and lambda per run). z_0 = z_s + lambda follows.
    The interval is the F-test on the summed chi2 with N the residuals (velocity on every
    layer, fluidity on the ``fluidity_zone`` layers) and P = (2 or 1) n_runs + 1 parameters;
    it takes the residual scales (the velocity standard errors, the fluidity scale) as
    comparable across runs.

    On three drawn runs with k = 10 (tests/test_dem_zs.py) this gives k = 10.00
    [9.90, 10.10] with xi fitted and 9.99 [9.91, 10.08] with xi = 2; with the fluidity on
    every layer at the fixed scale 0.02 (``fluidity_zone="all", phi_noise=False``, the
    behaviour before) 8.55 [8.11, 9.02] and 9.05 [8.65, 9.47].
    """
    if len(runs) == 0:
        raise InputError("fit_global_k_dem needs at least one run")
    probs = []
    for r in runs:
        try:
            probs.append(_DemProblem(r.z_m, r.vx_m_s, r.phi, z_s_m=r.z_s_m, theta_rad=r.theta_rad,
                                     H_m=r.H_m, R_m=r.R_m, d_m=r.d_m, omega_rad_s=r.omega_rad_s,
                                     sem_m_s=r.sem_m_s, packing=r.packing,
                                     fluidity_sigma=fluidity_sigma,
                                     fluidity_zone=fluidity_zone, phi_noise=phi_noise,
                                     g_m_s2=g_m_s2))
        except InputError as exc:
            raise InputError(f"run {r.label or '?'}: {exc}") from None
    grid = np.geomspace(0.3, 300.0, 31) if k_grid is None else np.sort(np.asarray(k_grid, float))
    if grid.size < 3 or np.any(grid <= 0):
        raise InputError("k_grid needs at least three positive values")
    fit_xi = xi is None
    names = (["xi"] if fit_xi else []) + ["lambda_m"]
    bounds = [(np.array(([xi_bounds[0]] if fit_xi else []) + [p.lam_min]),
               np.array(([xi_bounds[1]] if fit_xi else []) + [p.lam_max])) for p in probs]

    def unpack_for(k):
        def unpack(x):
            return (x[0], x[1], k) if fit_xi else (float(xi), x[0], k)
        return unpack

    sweep: list[dict[float, np.ndarray]] = [{} for _ in probs]

    def solve(i, k, record=False):
        p, (lo, hi) = probs[i], bounds[i]
        span = p.geo["H_m"] - p.z_s
        base = [lf * span + p.lam_min for lf in (0.05, 0.15, 0.4)]
        starts = [[2.0, b] for b in base] if fit_xi else [[b] for b in base]
        if sweep[i]:
            # warm start from the nearest solution of the sweep; only the sweep (in a fixed
            # order) records, so chi2(k) stays a function of k for the root finders
            near = min(sweep[i], key=lambda kk: abs(math.log(kk / k)))
            starts.append(sweep[i][near])
        unpack = unpack_for(k)
        best = None
        for x0 in starts:
            x0 = np.clip(x0, lo + 1e-6 * (hi - lo), hi - 1e-6 * (hi - lo))
            r = optimize.least_squares(lambda x: p.resid(*unpack(x)), x0, bounds=(lo, hi),
                                       x_scale=hi - lo, xtol=1e-10, ftol=1e-12)
            if best is None or r.cost < best.cost:
                best = r
        if record:
            sweep[i][float(k)] = best.x
        return best

    def total(k, record=False):
        return float(sum(2.0 * solve(i, k, record).cost for i in range(len(probs))))

    curve = np.array([total(k, record=True) for k in grid])
    i_min = int(np.argmin(curve))
    if 0 < i_min < grid.size - 1:
        r = optimize.minimize_scalar(lambda lk: total(math.exp(lk)),
                                     bounds=(math.log(grid[i_min - 1]), math.log(grid[i_min + 1])),
                                     method="bounded", options={"xatol": 1e-4})
        k_best, chi2_min = math.exp(r.x), float(r.fun)
        if curve[i_min] < chi2_min:
            k_best, chi2_min = float(grid[i_min]), float(curve[i_min])
    else:
        k_best, chi2_min = float(grid[i_min]), float(curve[i_min])
    N = sum(p.c.z.size + int(p.fl.sum()) for p in probs)
    P = len(names) * len(probs) + 1
    dof = max(N - P, 1)
    thr = chi2_min * (1.0 + _f_ppf(confidence, 1, dof) / dof)

    def crossing(a, b):
        return math.exp(optimize.brentq(lambda lk: total(math.exp(lk)) - thr, math.log(a),
                                        math.log(b), xtol=1e-4))

    above = curve > thr
    left = np.flatnonzero(above & (grid < k_best))
    right = np.flatnonzero(above & (grid > k_best))
    k_lo, open_lo = (crossing(grid[left[-1]], k_best), False) if left.size else (grid[0], True)
    k_hi, open_hi = (crossing(k_best, grid[right[0]]), False) if right.size else (grid[-1], True)
    notes = []
    if open_lo or open_hi:
        side = " and ".join(s for s, o in (("lower", open_lo), ("upper", open_hi)) if o)
        notes.append("the residual curve does not rise above the threshold within k_grid on the "
                     f"{side} side: these runs do not bound k there")
    if i_min in (0, grid.size - 1):
        notes.append("the minimum lies at the edge of k_grid; widen k_grid")
    well = (not open_lo) and (not open_hi) and (k_hi / k_lo < 2.0)
    fits = []
    for i, p in enumerate(probs):
        best = solve(i, k_best)
        lo, hi = bounds[i]
        fits.append(_dem_fit_result(p, best, unpack_for(k_best), names, lo, hi, fit_k=False))
    return DemGlobalKFit(
        k=float(k_best), k_ci=[float(k_lo), float(k_hi)], confidence=confidence,
        ci_open=[open_lo, open_hi], chi2_min=chi2_min, chi2_threshold=float(thr), n_points=N,
        n_params=P, k_grid=grid, chi2_curve=curve, well_constrained=bool(well),
        xi_fixed=None if fit_xi else float(xi), fits=fits, labels=[r.label for r in runs],
        notes=notes,
    )


# --------------------------------------------------------------------------------------------
# Model comparison
# --------------------------------------------------------------------------------------------


@dataclass
class _AltModel:
    name: str
    reference: str
    nl_names: list[str]
    amp_names: list[str]
    basis: Callable  # (z, theta_nl) -> (n, n_amp) basis of v_r
    nl_lo: Callable  # (H, d) -> array
    nl_hi: Callable
    nl_grid: Callable  # (H, d) -> list of starting theta_nl


def _creep_basis(z, p, H):
    z_i, zeta = p
    lin = np.where(z >= z_i, 1.0, np.exp((z - z_i) / zeta))
    slope = np.where(z >= z_i, z - z_i, 0.0)
    return np.column_stack([lin, slope])


def _bagnold_basis(z, p, H):
    (h,) = p
    y = H - z
    return np.where(y < h, h**1.5 - np.clip(y, 0, None) ** 1.5, 0.0)[:, None]


def _quadratic_basis(z, p, H):
    (z_b,) = p
    s = np.maximum(z - z_b, 0.0)
    return np.column_stack([s, s**2])


_ALT_MODELS = [
    _AltModel(
        "linear + exponential creep", "Komatsu et al. 2001; GDR MiDi 2004",
        ["z_i_m", "creep_length_m"], ["v_i_m_s", "shear_rate_1_s"], _creep_basis,
        lambda H, d: np.array([0.0, d / 10]), lambda H, d: np.array([H, H]),
        lambda H, d: [np.array([a * H, b * H]) for a in (0.5, 0.7, 0.85) for b in (0.02, 0.1)],
    ),
    _AltModel(
        "Bagnold heap", "Bagnold 1954; Silbert et al. 2001: v_r ~ h^1.5 - (H - z)^1.5 in a layer h",
        ["h_m"], ["a_1_sqrt_m_s"], _bagnold_basis,
        lambda H, d: np.array([d / 10]), lambda H, d: np.array([H]),
        lambda H, d: [np.array([f * H]) for f in (0.1, 0.25, 0.5, 0.8)],
    ),
    _AltModel(
        "quadratic (MRI)", "quadratic fits of MRI profiles in drums (e.g. Nakagawa et al. 1993)",
        ["z_b_m"], ["b_1_s", "c_1_m_s"], _quadratic_basis,
        lambda H, d: np.array([0.0]), lambda H, d: np.array([H]),
        lambda H, d: [np.array([f * H]) for f in (0.2, 0.5, 0.7, 0.85)],
    ),
]


def _fit_alt(alt: _AltModel, c: _Clean, v_d, H_m, d_m):
    y = (c.v - v_d) / c.sigma
    lo, hi = alt.nl_lo(H_m, d_m), alt.nl_hi(H_m, d_m)

    def amps(p):
        B = alt.basis(c.z, p, H_m) / c.sigma[:, None]
        coef, *_ = np.linalg.lstsq(B, y, rcond=None)
        return coef, B

    def resid(p):
        coef, B = amps(p)
        return B @ coef - y

    best = None
    for p0 in alt.nl_grid(H_m, d_m):
        p0 = np.clip(p0, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
        r = optimize.least_squares(resid, p0, bounds=(lo, hi), x_scale=hi - lo, diff_step=1e-6)
        if best is None or r.cost < best.cost:
            best = r
    coef, B = amps(best.x)
    vmod = v_d + (B * c.sigma[:, None]) @ coef
    params = dict(zip(alt.nl_names, best.x.tolist(), strict=True))
    params.update(dict(zip(alt.amp_names, coef.tolist(), strict=True)))
    return vmod, params, len(alt.nl_names) + len(alt.amp_names)


def _information(c, vmod, p):
    n = c.z.size
    res = c.v - vmod
    rmse = float(np.sqrt(np.mean(res**2)))
    if c.sem is not None:
        chi2 = float(np.sum((res / c.sem) ** 2))
        base = chi2
    else:
        rss = max(float(np.sum(res**2)), 1e-300)
        chi2 = float("nan")
        base = n * math.log(rss / n)
    aic = base + 2 * p
    aicc = aic + (2 * p * (p + 1) / (n - p - 1) if n - p - 1 > 0 else float("inf"))
    bic = base + p * math.log(n)
    return rmse, chi2, aic, aicc, bic


def compare_models(
    z_m, vx_m_s, *, theta_rad, H_m, R_m, d_m, omega_rad_s, k=1.0, xi=2.0, sem_m_s=None,
    z_min_m=None, z_max_m=None, g_m_s2=model.G_M_S2,
) -> pd.DataFrame:
    """Fit the same profile with the paper's model and classic alternatives; rank by AIC.

    Parameters
    ----------
    z_m, vx_m_s, theta_rad, H_m, R_m, d_m, omega_rad_s, sem_m_s, z_min_m, z_max_m
        As in :func:`fit_profile`.
    k, xi : float
        The paper's model is fitted twice: with this k fixed (2 parameters, k being a batch
        constant) and with k free (3 parameters).

    Returns
    -------
    pandas.DataFrame
        One row per model, sorted by AIC: ``model, reference, n_params, rmse_m_s, chi2, aic,
        aicc, bic, delta_aic, delta_bic, params``. Every model is v_x = v_d(z) + v_r(z) with
        v_r -> 0 in the bed:

        - fluidity (this paper): eq:shear_rate integrated, parameters (z_s, lambda) [+ k].
        - linear + exponential creep: v_r = v_i + gamma (z - z_i) above z_i,
          v_i exp((z - z_i)/zeta) below (4 parameters).
        - Bagnold heap: v_r = a (h^1.5 - (H - z)^1.5) for H - z < h, else 0 (2 parameters).
        - quadratic (MRI): v_r = b (z - z_b) + c (z - z_b)^2 above z_b, else 0 (3 parameters).

    Notes
    -----
    With standard errors, AIC = chi2 + 2p and BIC = chi2 + p ln n; without, the Gaussian
    likelihood with unknown variance gives AIC = n ln(RSS/n) + 2p, BIC = n ln(RSS/n) + p ln n.
    AICc adds the small-sample term 2p(p + 1)/(n - p - 1). Lower is better; a difference of
    more than ~10 is decisive, less than ~2 is none.
    """
    geo = dict(theta_rad=theta_rad, H_m=H_m, R_m=R_m, d_m=d_m, omega_rad_s=omega_rad_s)
    c = validate_profile(z_m, vx_m_s, sem_m_s=sem_m_s, z_min_m=z_min_m, z_max_m=z_max_m, **geo)
    v_d = model.drum_velocity(c.z, omega_rad_s, R_m)
    rows = []
    prob, res, _, _, _ = _fit_clean(c, **geo, k=k, xi=xi, g_m_s2=g_m_s2)
    p = prob.params(res.x)
    vmod = model.velocity_profile(c.z, **geo, **p, g_m_s2=g_m_s2)
    rows.append(("fluidity (this paper), k fixed", "Wang et al., eq:shear_rate", 2, vmod,
                 {"z_s_m": p["z_s_m"], "lambda_m": p["lambda_m"], "k": k, "xi": xi}))
    probk = _ProfileProblem(c, **geo, k=k, xi=xi, g_m_s2=g_m_s2, free=("z_s_m", "lambda_m", "k"))
    lo2, hi2, _ = _bounds(H_m, d_m, None)
    lo = np.concatenate([lo2, [0.05]])
    hi = np.concatenate([hi2, [200.0]])
    rk = _local_fit(probk, np.array([p["z_s_m"], p["lambda_m"], k]), lo, hi)
    pk = probk.params(rk.x)
    rows.append(("fluidity (this paper), k free", "Wang et al., eq:shear_rate", 3,
                 model.velocity_profile(c.z, **geo, **pk, g_m_s2=g_m_s2),
                 {"z_s_m": pk["z_s_m"], "lambda_m": pk["lambda_m"], "k": pk["k"], "xi": xi}))
    for alt in _ALT_MODELS:
        vm, params, npar = _fit_alt(alt, c, v_d, H_m, d_m)
        rows.append((alt.name, alt.reference, npar, vm, params))
    out = []
    for name, ref, npar, vm, params in rows:
        rmse, chi2, aic, aicc, bic = _information(c, vm, npar)
        out.append({"model": name, "reference": ref, "n_params": npar, "rmse_m_s": rmse,
                    "chi2": chi2, "aic": aic, "aicc": aicc, "bic": bic, "params": params})
    df = pd.DataFrame(out).sort_values("aic", kind="stable").reset_index(drop=True)
    df.insert(df.columns.get_loc("bic") + 1, "delta_aic", df["aic"] - df["aic"].min())
    df.insert(df.columns.get_loc("delta_aic") + 1, "delta_bic", df["bic"] - df["bic"].min())
    return df
