"""The Section III analysis of a DEM run made as the run goes, and kept in its checkpoint.

:func:`drumpiv.dem.analysis.analyze_states` reads every saved state back from ``dem.nc``
at the end of a run: a run could only be finished where its ``dem.nc`` was (100+ MB for a
150 r drum, too large to commit). :class:`OnlineAnalysis` computes, when each state is
made, what that analysis takes from the state:

* the state's surface line (slope, intercept, samples: the ``surface_series`` row), its
  time and drum angle, and a few scalars (the quick theta of the fallback, the wall force,
  the kinetic energy): the per-state table, ``states.csv`` beside the checkpoint;
* for a state of the averaging window, its per-layer sums in Sigma (the sums of
  ``_accumulate``: volumes, Voronoi cells, moment tensors, momenta...) added to the run's
  sums, and its per-layer mean v_x (for the standard error).

These arrays go into ``checkpoint.npz`` with the solver's (a few hundred kB: see
``docs/dem.md``), so a run resumes from its checkpoint alone, ``dem.nc`` or not, and at its
end :meth:`OnlineAnalysis.result` gives the :class:`~drumpiv.dem.analysis.DemAnalysis`
(profiles, summary, theta series).

Equal to the analysis of ``dem.nc``, bit for bit
------------------------------------------------
The state's arrays are rounded as ``dem.nc`` stores them (:func:`drumpiv.dem.states.as_saved`:
float32, read back as float64), go through the same functions (``_surface_row``,
``_accumulate_state``, ``_analysis_of_sums``), in the same order (the states in time
order), so the sums, the profiles and the summary are the same numbers (tested).

The averaging window is decided before the first state
------------------------------------------------------
The window (:func:`~drumpiv.dem.analysis.averaging_mask`: from one revolution on; a run
too short for it falls back to the second half of its rotation; a still drum, all states)
depends only on the times and drum angles of the states, which the configuration fixes:
the run's planned states give the window before the first one is made, so the states before
it never enter the sums, whichever rule applies. At the end the rule is applied again to
the states made and must give the same window; a run stopped early (a blow-up) whose own
window would differ has no online result (it says why) rather than a wrong one.
"""

from __future__ import annotations

import json
import math
import time
import warnings

import numpy as np
import pandas as pd

from drumpiv.camera.drum_frame import SURFACE_CHORD_FRACTION
from drumpiv.dem import analysis as an
from drumpiv.dem.states import as_saved
from drumpiv.errors import DrumpivError, InputError

__all__ = ["OnlineAnalysis", "STATE_TABLE_FILE", "DEFAULT_SETTINGS", "fallback_theta_deg"]

#: the per-state table written beside the checkpoint (for reading; the checkpoint holds the
#: same columns, which is what a resume uses)
STATE_TABLE_FILE = "states.csv"

#: the options of :func:`~drumpiv.dem.analysis.analyze_states` that shape the sums (fixed
#: before the first state, kept in the checkpoint); the others (k, the phi fit's wall cut,
#: the stress band, the velocity fit) only act at the end, in :meth:`OnlineAnalysis.result`
DEFAULT_SETTINGS = {"slice_width_r": 40.0, "layer_r": 1.5, "sample_spacing_r": 0.5,
                    "chord_fraction": SURFACE_CHORD_FRACTION, "clip_margin_r": 1.0,
                    "n_circle": 720, "t_start_s": None}

_PREFIX = "online_"
_FLOAT_COLUMNS = ("time_s", "drum_angle_rad", "slope", "intercept_m", "theta_quick_deg",
                  "wall_fx_N", "wall_fy_N", "wall_torque_N_m", "kinetic_energy_J")
_EXTRA = ("wall_fx_N", "wall_fy_N", "wall_torque_N_m", "kinetic_energy_J")


def _revolutions(drum_angle_rad) -> np.ndarray:
    """As :func:`drumpiv.dem.analysis.state_revolutions` does from ``drum_angle_rad``."""
    return np.abs(np.asarray(drum_angle_rad, dtype=float)) / (2.0 * np.pi)


def fallback_theta_deg(time_s, theta_quick_deg, omega_rad_s: float) -> float:
    """Mean quick theta (:func:`~drumpiv.dem.quick_theta.quick_theta_deg`) from one revolution on.

    Or from half the run if it is shorter; the summary's theta when the analysis failed.
    """
    t = np.asarray(time_s, dtype=float)
    if t.size == 0:
        return float("nan")
    period = 2 * math.pi / omega_rad_s if omega_rad_s > 0 else t[-1] / 2
    sel = np.nonzero(t >= min(period, 0.5 * t[-1]))[0]
    th = np.asarray(theta_quick_deg, dtype=float)[sel]
    return float(np.nanmean(th)) if th.size else float("nan")


class OnlineAnalysis:
    """The per-state table and the per-layer sums of a run, added to as its states are made.

    Build it with :meth:`for_run` (a new rotation) or :meth:`from_checkpoint` (a resumed
    one); call :meth:`add_state` for every state in time order, :meth:`arrays` and
    :meth:`meta` at every checkpoint, :meth:`result` at the end.

    Parameters
    ----------
    R_m, r_mean_m, g_m_s2, omega_rad_s, eta : float
        The drum (as ``dem.nc``'s attributes give them).
    rotation : {"cw", "ccw"}
        Sense of rotation (the analysis of ``dem.nc`` reads it from the attributes too).
    radius_m, r0_m, mass_kg : array
        Per grain (circumscribed radius, arm half-thickness, mass).
    density_kg_m2 : float
        Grain density: the grain areas are ``mass / density``, as from ``dem.nc``.
    time_s, drum_angle_rad : array
        Of every state the run will make, in order: they fix the averaging window.
    settings : dict, optional
        Options of the sums (:data:`DEFAULT_SETTINGS`).
    """

    def __init__(self, *, R_m, r_mean_m, g_m_s2, omega_rad_s, eta, rotation, radius_m, r0_m,
                 mass_kg, density_kg_m2, time_s, drum_angle_rad, settings=None):
        self.settings = {**DEFAULT_SETTINGS, **(settings or {})}
        unknown = set(self.settings) - set(DEFAULT_SETTINGS)
        if unknown:
            raise InputError(f"unknown online analysis settings: {sorted(unknown)}")
        S = self.settings
        if S["slice_width_r"] <= 0 or S["layer_r"] <= 0:
            raise InputError("slice_width_r and layer_r must be > 0")
        self.R_m, self.r_mean_m, self.g_m_s2 = float(R_m), float(r_mean_m), float(g_m_s2)
        self.omega_rad_s, self.eta, self.rotation = float(omega_rad_s), float(eta), rotation
        self.radius = np.asarray(radius_m, dtype=float)
        self.r0 = np.asarray(r0_m, dtype=float)
        self.mass = np.asarray(mass_kg, dtype=float)
        self.density_kg_m2 = float(density_kg_m2)
        self.areas = self.mass / self.density_kg_m2  # as grain_areas of dem.nc
        self.plan_time_s = np.asarray(time_s, dtype=float)
        self.plan_angle_rad = np.asarray(drum_angle_rad, dtype=float)
        n = self.plan_time_s.size
        self.dz_m = S["layer_r"] * self.r_mean_m
        self.n_layers = an._n_layers(self.R_m, self.dz_m)
        self.error: str | None = None
        with warnings.catch_warnings():  # the fallback's warning is for the end, as from dem.nc
            warnings.simplefilter("ignore")
            try:
                self.mask, self.rule = an.averaging_mask(
                    _revolutions(self.plan_angle_rad), self.plan_time_s, S["t_start_s"])
            except InputError as exc:  # no state to average: said at the end, as from dem.nc
                self.mask, self.rule = np.zeros(n, dtype=bool), ""
                self.error = str(exc)
        self.n_done = 0
        self.columns = {k: np.full(n, np.nan) for k in _FLOAT_COLUMNS}
        self.n_samples = np.zeros(n, dtype=np.int64)
        self.acc = an._new_accumulator(self.n_layers)
        self.per_state: list[np.ndarray] = []
        self.wall_s = 0.0

    # -- construction ------------------------------------------------------------------
    @classmethod
    def for_run(cls, cfg, sysm, time_s, drum_angle_rad, settings=None) -> OnlineAnalysis:
        """For a run of configuration ``cfg`` (a ``DemConfig``) on the settled ``sysm``."""
        return cls(R_m=cfg.R_m, r_mean_m=cfg.r_mean_m, g_m_s2=cfg.g_m_s2,
                   omega_rad_s=cfg.omega_rad_s, eta=cfg.eta, rotation=cfg.rotation,
                   radius_m=sysm.radius, r0_m=sysm.r0, mass_kg=sysm.mass,
                   density_kg_m2=sysm.density_kg_m2, time_s=time_s,
                   drum_angle_rad=drum_angle_rad, settings=settings)

    @staticmethod
    def in_checkpoint(arrays: dict, meta: dict) -> bool:
        """Whether a checkpoint holds an online analysis."""
        return f"{_PREFIX}settings" in meta

    @classmethod
    def from_checkpoint(cls, arrays: dict, meta: dict, cfg, sysm, time_s,
                        drum_angle_rad) -> OnlineAnalysis:
        """The analysis as a checkpoint left it (its own settings; the plan is checked)."""
        settings = json.loads(meta[f"{_PREFIX}settings"])
        self = cls.for_run(cfg, sysm, time_s, drum_angle_rad, settings=settings)
        if not np.array_equal(np.asarray(arrays[f"{_PREFIX}mask"], dtype=bool), self.mask):
            raise InputError("cannot resume the run's analysis: the checkpoint's averaging "
                             "window is not the configuration's")
        n = int(meta[f"{_PREFIX}n_done"])
        for k in _FLOAT_COLUMNS:
            self.columns[k][:n] = arrays[f"{_PREFIX}{k}"]
        self.n_samples[:n] = arrays[f"{_PREFIX}n_samples"]
        for k in an.ACCUMULATOR_KEYS:
            self.acc[k][...] = arrays[f"{_PREFIX}acc_{k}"]
        self.per_state = list(np.array(arrays[f"{_PREFIX}per_state"], dtype=float))
        self.n_done = n
        self.error = str(meta[f"{_PREFIX}error"]) or None
        self.wall_s = float(meta[f"{_PREFIX}wall_s"])
        return self

    # -- the states ----------------------------------------------------------------------
    def add_state(self, time_s: float, drum_angle_rad: float, grains: dict,
                  extra: dict | None = None) -> None:
        """Add the next state (its per-grain arrays as the solver has them, float64).

        A state the analysis cannot take (too few grains for a surface: a drum too small)
        stops the analysis, not the run: :attr:`error` keeps why, :meth:`result` raises it,
        and the table goes on (time, quick theta, wall force).
        """
        from drumpiv.dem.quick_theta import quick_theta_deg  # noqa: PLC0415

        t0 = time.perf_counter()
        k = self.n_done
        if k >= self.plan_time_s.size:
            raise InputError(f"the run planned {self.plan_time_s.size} states; this is one more")
        if time_s != self.plan_time_s[k]:
            raise InputError(f"state {k} at t = {time_s!r} s, planned at "
                             f"{self.plan_time_s[k]!r} s")
        st = {name: v.astype(float) for name, v in as_saved(grains).items()}
        c = self.columns
        c["time_s"][k] = time_s
        c["drum_angle_rad"][k] = drum_angle_rad
        c["theta_quick_deg"][k] = quick_theta_deg(st["x_m"], st["y_m"], self.R_m,
                                                  self.r_mean_m)
        for name in _EXTRA:
            c[name][k] = (extra or {}).get(name, np.nan)
        if self.error is None:
            S = self.settings
            try:
                slope, intercept, n_samples = an._surface_row(
                    st["x_m"], st["y_m"], st["angle_rad"], R_m=self.R_m, radius_m=self.radius,
                    r0_m=self.r0, sample_spacing_m=S["sample_spacing_r"] * self.r_mean_m,
                    chord_fraction=S["chord_fraction"])
                c["slope"][k], c["intercept_m"][k] = slope, intercept
                self.n_samples[k] = n_samples
                if self.mask[k]:
                    line = an._line_to_surface(slope, intercept, self.R_m, self.rotation)
                    self.per_state.append(an._accumulate_state(
                        self.acc, st, line, R=self.R_m,
                        half_width=0.5 * S["slice_width_r"] * self.r_mean_m, dz=self.dz_m,
                        n_layers=self.n_layers, areas=self.areas, radius=self.radius,
                        mass=self.mass, clip_margin_m=S["clip_margin_r"] * self.r_mean_m,
                        n_circle=int(S["n_circle"])))
            except (DrumpivError, ValueError) as exc:
                self.error = str(exc)
        self.n_done = k + 1
        self.wall_s += time.perf_counter() - t0

    def replay(self, ds, n_states: int) -> None:
        """Add the first ``n_states`` states of ``dem.nc`` (a run checkpointed without an
        online analysis, by older code, taken up with one)."""
        names = an.STATE_VARS + ("angle_rad", "n_contacts") + _EXTRA
        t = np.asarray(ds["time_s"].values, dtype=float)
        ang = np.asarray(ds["drum_angle_rad"].values, dtype=float)
        grain_names = [k for k in names if k not in _EXTRA]
        for i, st in an._iter_states(ds, np.arange(n_states), grain_names):
            extra = {k: float(ds[k].values[i]) for k in _EXTRA if k in ds}
            self.add_state(float(t[i]), float(ang[i]), st, extra)

    # -- checkpoint ----------------------------------------------------------------------
    def arrays(self) -> dict:
        """The arrays for ``checkpoint.npz`` (names prefixed ``online_``)."""
        n = self.n_done
        out = {f"{_PREFIX}{k}": v[:n] for k, v in self.columns.items()}
        out[f"{_PREFIX}n_samples"] = self.n_samples[:n]
        out[f"{_PREFIX}mask"] = self.mask
        out.update({f"{_PREFIX}acc_{k}": v for k, v in self.acc.items()})
        out[f"{_PREFIX}per_state"] = np.array(self.per_state, dtype=float).reshape(
            -1, self.n_layers)
        return out

    def meta(self) -> dict:
        """The scalars for the checkpoint's meta (names prefixed ``online_``)."""
        return {f"{_PREFIX}settings": json.dumps(self.settings, sort_keys=True),
                f"{_PREFIX}n_done": self.n_done, f"{_PREFIX}error": self.error or "",
                f"{_PREFIX}wall_s": self.wall_s}

    # -- results -------------------------------------------------------------------------
    def _rows(self, n):
        c = self.columns
        return [(float(c["slope"][i]), float(c["intercept_m"][i]), int(self.n_samples[i]))
                for i in range(n)]

    def table(self) -> pd.DataFrame:
        """The per-state table of the states made so far (``states.csv``).

        ``time_s, revolutions, theta_deg, H_m, c_m, averaged`` (the theta series of the
        analysis; NaN after a state it could not take), ``theta_quick_deg``, ``n_samples``,
        ``wall_fx_N, wall_fy_N, wall_torque_N_m, kinetic_energy_J``.
        """
        n = self.n_done
        c = self.columns
        series = an._series_table(c["time_s"][:n], _revolutions(c["drum_angle_rad"][:n]),
                                  self._rows(n), self.R_m, self.rotation)
        series = series.drop(columns=["slope", "intercept_m", "rotation"])
        series["averaged"] = self.mask[:n]
        series["theta_quick_deg"] = c["theta_quick_deg"][:n]
        series["n_samples"] = self.n_samples[:n]
        for name in _EXTRA:
            series[name] = c[name][:n]
        return series

    def write_table(self, path) -> None:
        from drumpiv.io import write_csv  # noqa: PLC0415

        write_csv(path, self.table(), float_format="%.10g")

    def fallback_theta_deg(self) -> float:
        """The summary's theta when the analysis failed (:func:`fallback_theta_deg`)."""
        n = self.n_done
        return fallback_theta_deg(self.columns["time_s"][:n],
                                  self.columns["theta_quick_deg"][:n], self.omega_rad_s)

    def result(self, *, k: float | None = None, wall_exclusion_d: float = 2.0,
               stress_z_range: tuple[float, float] = (0.05, 0.92),
               fit_velocity: bool = True) -> an.DemAnalysis:
        """The :class:`~drumpiv.dem.analysis.DemAnalysis` of the states made.

        What :func:`~drumpiv.dem.analysis.analyze_states` gives for the same states (with
        this object's settings and these options).

        Raises
        ------
        InputError
            The analysis could not take a state (:attr:`error`), no state was made, or the
            run stopped where its averaging window is not the one planned.
        """
        if self.error is not None:
            raise InputError(self.error)
        n = self.n_done
        if n == 0:
            raise InputError("the states dataset holds no saved state")
        c = self.columns
        series = an._series_table(c["time_s"][:n], _revolutions(c["drum_angle_rad"][:n]),
                                  self._rows(n), self.R_m, self.rotation)
        # the rule again on the states made (its fallback warns here, as from dem.nc): the
        # sums hold the planned window's states, so the two windows must be one
        mask, rule = an.averaging_mask(series["revolutions"], series["time_s"],
                                       self.settings["t_start_s"])
        if not np.array_equal(mask, self.mask[:n]):
            raise InputError(
                f"the run stopped after {n} of its {self.plan_time_s.size} states, where the "
                f"averaging rule ({rule}) is not the window planned for the whole run "
                f"({self.rule}): no profiles from the run's sums (analyse dem.nc if saved)")
        per_state = np.array(self.per_state, dtype=float).reshape(-1, self.n_layers)
        S = self.settings
        return an._analysis_of_sums(
            series, mask, rule, self.acc, per_state, R_m=self.R_m, r_mean_m=self.r_mean_m,
            g_m_s2=self.g_m_s2, omega_rad_s=self.omega_rad_s, eta=self.eta,
            n_grains=int(self.radius.size), n_states=n, rho0_kg_m2=self.density_kg_m2,
            slice_width_r=S["slice_width_r"], layer_r=S["layer_r"], k=k,
            wall_exclusion_d=wall_exclusion_d, stress_z_range=stress_z_range,
            fit_velocity=fit_velocity)
