"""The v_x fluctuations in Sigma that a PIV measurement should find, from the DEM states alone.

``drumpiv analyze --mode ensemble`` reports per band a fluctuation RMS ``vx_rms_m_s``
(:func:`drumpiv.piv.ensemble.ensemble_result`): the standard deviation of the displacement PDF
``p`` in ``<C> = <A> ⊛ p``, where ``<C>`` is the cross-correlation of frame A's texture in the
band (Sigma's columns) with frame B, summed over every pixel of the band and every pair. ``p``
is then the distribution of the displacement *of the texture* -- over the band's pixels and the
pairs -- between two frames ``dt`` apart, divided by ``dt``. It is neither the per-grain
velocity std of the DEM analysis (``profiles.csv``: instantaneous velocities of the grain
centres, 40 r wide, 1.5 r layers) nor the temporal std of a window-mean velocity (what the pair
mode's ``vx_std_m_s`` estimates), and this module computes all three from the states, apart
from any image or PIV code, so that the ensemble can be checked against the right one.

For a pair of states (A at ``t``, B at ``t + dt``) in the surface frame of the pair's mean
angle (the frame the ensemble resamples both images into), every grain's displacement
velocity is ``u = (x_B - x_A) . e_x / dt``. A grain of radius r centred at ``(x_c, z_c)`` in A
covers the row at height ``z`` over a chord ``2 sqrt(r^2 - (z - z_c)^2)``; the part of that
chord inside Sigma (``|x_s| <= w/2``) is its weight in the row (its share of the row's
texture). Per row (``row_edges_m``, e.g. 0.1 d as the ensemble's bands):

* ``std_texture``: the weighted std of u over every (grain, pair) -- the std of the texture's
  displacement PDF, the quantity the ensemble RMS estimates;
* ``std_window``: the temporal std over the pairs of the row's weighted mean u (the window
  mean, Sigma wide and a row tall) -- the fluctuation of a window-averaged velocity;
* ``std_within``: the pair-averaged spatial std within the row, so that
  ``std_texture^2 = std_window^2 + std_within^2`` exactly (weighted by each pair's weight);
* ``std_shear``: the part of ``std_texture`` due to the mean profile alone: the weighted std
  of ``<u>(z_c)`` (the mean displacement velocity of the grains centred at ``z_c``) over the
  grains covering the row. A row at z carries texture of grains centred up to r away, moving
  at the mean velocity of *their* height: a mean shear ``dv/dz`` gives
  ``std_shear ~ |dv/dz| r / 2`` even without any fluctuation.

Per grain centre, in bins (``bin_edges_m``, the pipeline's 0.5 d bins) and Sigma:
``grain_std_inst_m_s`` (instantaneous v_x of state A: the DEM's per-grain std, as
``profiles.csv`` but with Sigma's width and these bins), ``grain_std_disp_m_s`` (the same
grains' displacement velocity u: what a frame pair can see at all -- collisions faster than
``dt`` average out) and ``window_std_centres_m_s`` (the temporal std of the per-pair mean u of
the centres in the bin's window, Sigma wide and a bin tall: the grain-centre window average).

The texture is the grains' disks (the renderer's shading does not turn with a grain, only its
small mark does, so a disk's texture moves with its centre; grain rotation is ignored). For
crosses the circumscribed disk stands for the grain: an approximation.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from drumpiv.camera.drum_frame import ROTATIONS, surface_basis
from drumpiv.errors import InputError

__all__ = ["SliceFluctuations", "slice_fluctuations_from_states"]


class SliceFluctuations:
    """Streaming sums of the texture and grain-centre v_x statistics in Sigma, pair by pair.

    Parameters
    ----------
    R_m : float
        Drum radius (``z`` is measured from the wall on Sigma, ``z = X . e_z + R``).
    half_width_m : float
        Half width of Sigma, ``w/2``.
    rotation : {"cw", "ccw"}
        Sense of rotation (the surface frame's basis).
    row_edges_m : array_like
        Increasing edges in z of the texture rows (e.g. 0.1 d apart, the ensemble's bands).
    bin_edges_m : array_like
        Increasing edges in z of the grain-centre bins (the pipeline's 0.5 d bins).

    Notes
    -----
    Memory is per pair one row of sums per row and per bin (a few kB), and one
    ``(rows, rows)`` matrix of texture weight by grain-centre row for ``std_shear``.
    """

    def __init__(self, R_m: float, half_width_m: float, rotation: str, row_edges_m,
                 bin_edges_m):
        if rotation not in ROTATIONS:
            raise InputError(f"rotation must be one of {ROTATIONS}, got {rotation!r}")
        self.R_m = float(R_m)
        self.half_width_m = float(half_width_m)
        self.rotation = rotation
        self.row_edges_m = np.asarray(row_edges_m, dtype=float)
        self.bin_edges_m = np.asarray(bin_edges_m, dtype=float)
        for name, e in (("row_edges_m", self.row_edges_m), ("bin_edges_m", self.bin_edges_m)):
            if e.ndim != 1 or e.size < 2 or np.any(np.diff(e) <= 0):
                raise InputError(f"{name} must be increasing, with at least one interval")
        if not self.half_width_m > 0:
            raise InputError("half_width_m must be > 0")
        nr = self.row_edges_m.size - 1
        self._row_w: list[np.ndarray] = []  # per pair: texture weight per row
        self._row_wu: list[np.ndarray] = []
        self._row_wu2: list[np.ndarray] = []
        # texture weight of row k from grains whose centre lies in row j (for std_shear), and
        # the centres' displacement sums per row (their mean <u>(z_c))
        self._shear_w = np.zeros((nr, nr))
        self._crow_n = np.zeros(nr)
        self._crow_u = np.zeros(nr)
        self._bin_n: list[np.ndarray] = []
        self._bin_u: list[np.ndarray] = []
        self._bin_u2: list[np.ndarray] = []
        self._bin_v: list[np.ndarray] = []
        self._bin_v2: list[np.ndarray] = []

    @property
    def n_pairs(self) -> int:
        return len(self._row_w)

    def add_pair(self, xa_m, ya_m, xb_m, yb_m, radius_m, theta_rad: float, dt_s: float,
                 vxa_m_s=None, vya_m_s=None) -> None:
        """Add one pair of states (drum frame, Y up) seen in the surface frame of ``theta_rad``.

        Parameters
        ----------
        xa_m, ya_m, xb_m, yb_m : array_like
            Grain centres in state A and state B (the same grains, in the same order).
        radius_m : array_like or float
            Grain radii (the disk whose chord weighs a grain in a row).
        theta_rad : float
            Surface angle of the pair (the ensemble resamples both frames with the pair's mean).
        dt_s : float
            Time from A to B.
        vxa_m_s, vya_m_s : array_like, optional
            Instantaneous velocities in A, for ``grain_std_inst_m_s``.
        """
        if not dt_s > 0:
            raise InputError("dt_s must be > 0")
        e_x, e_z = surface_basis(float(theta_rad), self.rotation)
        xa, ya = np.asarray(xa_m, dtype=float), np.asarray(ya_m, dtype=float)
        xb, yb = np.asarray(xb_m, dtype=float), np.asarray(yb_m, dtype=float)
        r = np.broadcast_to(np.asarray(radius_m, dtype=float), xa.shape)
        xs = xa * e_x[0] + ya * e_x[1]
        zc = xa * e_z[0] + ya * e_z[1] + self.R_m
        u = ((xb - xa) * e_x[0] + (yb - ya) * e_x[1]) / float(dt_s)
        ok = np.isfinite(xs) & np.isfinite(zc) & np.isfinite(u) & (r > 0)
        self._add_rows(xs[ok], zc[ok], u[ok], r[ok])
        # grain centres in Sigma, by bin
        nb = self.bin_edges_m.size - 1
        b = np.searchsorted(self.bin_edges_m, zc, side="right") - 1
        sel = ok & (np.abs(xs) <= self.half_width_m) & (b >= 0) & (b < nb)
        bs, us = b[sel], u[sel]
        self._bin_n.append(np.bincount(bs, minlength=nb).astype(float))
        self._bin_u.append(np.bincount(bs, weights=us, minlength=nb))
        self._bin_u2.append(np.bincount(bs, weights=us * us, minlength=nb))
        if vxa_m_s is not None and vya_m_s is not None:
            v = (np.asarray(vxa_m_s, dtype=float) * e_x[0]
                 + np.asarray(vya_m_s, dtype=float) * e_x[1])[sel]
            fin = np.isfinite(v)
            self._bin_v.append(np.bincount(bs[fin], weights=v[fin], minlength=nb))
            self._bin_v2.append(np.bincount(bs[fin], weights=v[fin] ** 2, minlength=nb))

    def _add_rows(self, xs, zc, u, r):
        e = self.row_edges_m
        nr = e.size - 1
        hw = self.half_width_m
        near = np.abs(xs) <= hw + r  # a grain whose disk reaches into Sigma
        xs, zc, u, r = xs[near], zc[near], u[near], r[near]
        w = np.zeros(nr)
        wu = np.zeros(nr)
        wu2 = np.zeros(nr)
        if xs.size:
            dz = float(np.min(np.diff(e)))
            n_off = int(math.ceil(2.0 * float(r.max()) / dz)) + 2
            # each grain's candidate rows: from the row of its lowest point up
            first = np.searchsorted(e, zc - r, side="right") - 1
            k = first[:, None] + np.arange(n_off)[None, :]
            inside = (k >= 0) & (k < nr)
            kc = np.clip(k, 0, nr - 1)
            z_row = 0.5 * (e[kc] + e[kc + 1])
            h2 = r[:, None] ** 2 - (z_row - zc[:, None]) ** 2
            half = np.sqrt(np.clip(h2, 0.0, None))
            # the chord's length inside Sigma, times the row's height: the grain's area there
            lo = np.maximum(xs[:, None] - half, -hw)
            hi = np.minimum(xs[:, None] + half, hw)
            wt = np.where(inside & (h2 > 0), np.clip(hi - lo, 0.0, None), 0.0)
            wt *= (e[kc + 1] - e[kc])
            kk = kc.ravel()
            wf = wt.ravel()
            uu = np.broadcast_to(u[:, None], wt.shape).ravel()
            w = np.bincount(kk, weights=wf, minlength=nr)
            wu = np.bincount(kk, weights=wf * uu, minlength=nr)
            wu2 = np.bincount(kk, weights=wf * uu * uu, minlength=nr)
            # the weight each centre row gives each texture row, and the centres' own means
            crow = np.searchsorted(e, zc, side="right") - 1
            cin = (crow >= 0) & (crow < nr)
            cc = np.broadcast_to(np.clip(crow, 0, nr - 1)[:, None], wt.shape).ravel()
            wc = np.where(np.broadcast_to(cin[:, None], wt.shape), wt, 0.0).ravel()
            np.add.at(self._shear_w, (kk, cc), wc)
            centred = cin & (np.abs(xs) <= hw)
            self._crow_n += np.bincount(crow[centred], minlength=nr)
            self._crow_u += np.bincount(crow[centred], weights=u[centred], minlength=nr)
        self._row_w.append(w)
        self._row_wu.append(wu)
        self._row_wu2.append(wu2)

    def rows(self) -> pd.DataFrame:
        """Per texture row: ``z_m, weight, mean_m_s, std_texture_m_s, std_window_m_s,
        std_within_m_s, std_shear_m_s, n_pairs`` (pairs whose row had texture)."""
        if self.n_pairs == 0:
            raise InputError("no pair was added")
        W = np.array(self._row_w)
        S = np.array(self._row_wu)
        S2 = np.array(self._row_wu2)
        e = self.row_edges_m
        tot = W.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = S.sum(axis=0) / tot
            var_tex = S2.sum(axis=0) / tot - mean**2
            Up = np.where(W > 0, S / W, np.nan)  # each pair's window mean
            dev = np.where(W > 0, W * (Up - mean[None, :]) ** 2, 0.0)
            var_win = dev.sum(axis=0) / tot
            var_in = np.clip(var_tex - var_win, 0.0, None)
            # <u>(z_c) of the centre rows (those with no centre in Sigma take the nearest)
            cu = self._crow_u / self._crow_n
        z = 0.5 * (e[:-1] + e[1:])
        good = np.isfinite(cu)
        cu = np.interp(z, z[good], cu[good]) if good.any() else np.full_like(z, np.nan)
        sw = self._shear_w
        with np.errstate(invalid="ignore", divide="ignore"):
            sws = sw.sum(axis=1)
            m_sh = sw @ cu / sws
            var_sh = sw @ (cu**2) / sws - m_sh**2
        return pd.DataFrame({
            "z_m": z,
            "weight": tot,
            "mean_m_s": mean,
            "std_texture_m_s": np.sqrt(np.clip(var_tex, 0.0, None)),
            "std_window_m_s": np.sqrt(np.clip(var_win, 0.0, None)),
            "std_within_m_s": np.sqrt(var_in),
            "std_shear_m_s": np.sqrt(np.clip(var_sh, 0.0, None)),
            "n_pairs": (W > 0).sum(axis=0),
        })

    def bins(self) -> pd.DataFrame:
        """Per bin of ``bin_edges_m``: the rows' texture statistics averaged over the rows
        whose centre falls in the bin (as :func:`drumpiv.piv.ensemble.to_profile` averages
        the bands' RMS), and the grain-centre statistics.

        Columns ``z_m, n_grains`` (grain-pair samples), ``vx_disp_m_s`` (mean u),
        ``grain_std_inst_m_s``, ``grain_std_disp_m_s``, ``window_std_centres_m_s``,
        ``std_texture_m_s, std_window_m_s, std_within_m_s, std_shear_m_s``.
        """
        rows = self.rows()
        e = self.bin_edges_m
        nb = e.size - 1
        N = np.array(self._bin_n)
        U = np.array(self._bin_u)
        U2 = np.array(self._bin_u2)
        n = N.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = U.sum(axis=0) / n
            g_disp = np.sqrt(np.clip(U2.sum(axis=0) / n - mean**2, 0.0, None))
            Up = np.where(N > 0, U / N, np.nan)
            # the window mean's temporal std, pairs weighted by their grains (as the rows)
            win = np.sqrt(np.nansum(np.where(N > 0, N * (Up - mean) ** 2, 0.0), axis=0) / n)
            if self._bin_v:
                V = np.array(self._bin_v).sum(axis=0)
                V2 = np.array(self._bin_v2).sum(axis=0)
                g_inst = np.sqrt(np.clip(V2 / n - (V / n) ** 2, 0.0, None))
            else:
                g_inst = np.full(nb, np.nan)
        idx = np.searchsorted(e, rows["z_m"].to_numpy(), side="right") - 1
        out = {"z_m": 0.5 * (e[:-1] + e[1:]), "n_grains": n.astype(int), "vx_disp_m_s": mean,
               "grain_std_inst_m_s": g_inst, "grain_std_disp_m_s": g_disp,
               "window_std_centres_m_s": win}
        for col in ("std_texture_m_s", "std_window_m_s", "std_within_m_s", "std_shear_m_s"):
            vals = rows[col].to_numpy()
            has = rows["weight"].to_numpy() > 0
            col_out = np.full(nb, np.nan)
            for i in range(nb):
                s = (idx == i) & has & np.isfinite(vals)
                if s.any():
                    col_out[i] = float(np.mean(vals[s]))
            out[col] = col_out
        return pd.DataFrame(out)


def slice_fluctuations_from_states(ds, frames_time_s, frames_theta_rad, *, slice_width_m: float,
                                   row_m: float, bin_edges_m, pair_gap: int = 1,
                                   rtol: float = 1e-6) -> SliceFluctuations:
    """:class:`SliceFluctuations` of the consecutive frames of a film of DEM states.

    Parameters
    ----------
    ds : xarray.Dataset
        The states (``dem.nc``, :func:`drumpiv.dem.render.open_run`).
    frames_time_s, frames_theta_rad : array_like
        The filmed frames' times and surface angles (``truth.json``: ``frames_time_s`` and
        ``frames_theta_deg`` in radians). Every frame time must be a saved state (a film at
        the save rate, or a divisor of it).
    slice_width_m : float
        Sigma's width w.
    row_m : float
        Height of the texture rows (from the wall, ``0, row_m, 2 row_m, ...``).
    bin_edges_m : array_like
        The grain-centre bins (e.g. the ensemble's ``profile.csv`` bins).
    pair_gap : int
        Frames from A to B (``analyze --pair-gap``).

    Returns
    -------
    SliceFluctuations
        One pair per frame ``k`` and ``k + pair_gap``, seen with their mean angle.
    """
    t_state = np.asarray(ds["time_s"].values, dtype=float)
    tf = np.asarray(frames_time_s, dtype=float)
    th = np.asarray(frames_theta_rad, dtype=float)
    step = float(np.median(np.diff(t_state)))
    idx = np.searchsorted(t_state, tf - rtol * step)
    idx = np.clip(idx, 0, len(t_state) - 1)
    if np.any(np.abs(t_state[idx] - tf) > rtol * step + 1e-12):
        raise InputError("every frame time must be a saved state (film at the save rate)")
    R = float(ds.attrs["R_m"])
    r = np.asarray(ds["radius_m"].values, dtype=float)
    top = float(np.max(np.asarray(bin_edges_m, dtype=float)))
    row_edges = np.arange(0.0, top + row_m, row_m)
    acc = SliceFluctuations(R, 0.5 * slice_width_m, str(ds.attrs["rotation"]), row_edges,
                            bin_edges_m)
    fields = ("x_m", "y_m", "vx_m_s", "vy_m_s")
    sub = ds[list(fields)].isel(time=np.unique(idx))
    arrays = {f: np.asarray(sub[f].values, dtype=float) for f in fields}
    where = {int(i): j for j, i in enumerate(np.unique(idx))}
    for k in range(len(tf) - pair_gap):
        a, b = where[int(idx[k])], where[int(idx[k + pair_gap])]
        dt = float(t_state[idx[k + pair_gap]] - t_state[idx[k]])
        acc.add_pair(arrays["x_m"][a], arrays["y_m"][a], arrays["x_m"][b], arrays["y_m"][b], r,
                     0.5 * (th[k] + th[k + pair_gap]), dt, arrays["vx_m_s"][a],
                     arrays["vy_m_s"][a])
    return acc
