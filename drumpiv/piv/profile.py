"""The time-averaged profile v_x(z) in the slice Sigma: streaming bins, repeats, checks.

* :class:`ProfileAccumulator` takes the vectors of one frame pair at a time
  (:class:`drumpiv.piv.strip.SliceField`) and keeps per ``z`` bin a count, a mean and a sum of
  squared
  deviations (Welford / Chan et al.), so memory does not grow with the video's length, and two
  accumulators (chunks of one video run in worker processes) merge to the serial result.
* :class:`Profile` is the result: ``z, mean, std, sem, n`` per bin, as a table or an xarray
  Dataset with units.
* :func:`combine_repeats` averages the profiles of repeated videos, with the spread between
  repeats as the uncertainty; :func:`mean_with_spread` does the same for H and θ.
* :func:`check_profile` turns "PIV found almost nothing" into a clear :class:`InputError`.

Standard error: vectors of one pair are not independent (overlapping windows, one frame's
texture), and consecutive pairs share their grains. So the standard error is not ``std/√n``
over vectors; it is computed from the per-block means of ``v_x`` in each bin, a block being
``block_pairs`` consecutive pairs (1 by default: one pair = one sample), as in the batch-means
method: ``sem = std(block means) / √n_blocks``. Take ``block_pairs`` about the correlation time
of the flow in frames when it matters.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from drumpiv.errors import InputError

__all__ = [
    "Profile",
    "ProfileAccumulator",
    "bin_edges",
    "combine_repeats",
    "pad_bins",
    "trim_empty_bins",
    "mean_with_spread",
    "check_profile",
]

PROFILE_COLUMNS = ("z_m", "vx_m_s", "vx_std_m_s", "vx_sem_m_s", "n")


def bin_edges(H_m: float, d_m: float, bin_d: float = 0.5) -> np.ndarray:
    """Bin edges in ``z`` from the wall (0) to the free surface (``H_m``), about ``bin_d·d`` wide.

    The number of bins is ``round(H / (bin_d d))`` (at least 1) and the bins are stretched to
    end exactly at ``H``, so the top bin always lies against the surface, where the model's
    parameters are decided.
    """
    if not (H_m > 0 and d_m > 0 and bin_d > 0):
        raise InputError(f"bin_edges needs H, d and bin_d > 0, got {H_m}, {d_m}, {bin_d}")
    n = max(1, int(round(H_m / (bin_d * d_m))))
    return np.linspace(0.0, float(H_m), n + 1)


# ----------------------------------------------------------------------------- streaming


class _Moments:
    """Per-bin count, mean and sum of squared deviations, combined with Chan et al.'s formula."""

    def __init__(self, n_bins: int):
        self.n = np.zeros(n_bins)
        self.mean = np.zeros(n_bins)
        self.m2 = np.zeros(n_bins)

    def add_batch(self, idx: np.ndarray, x: np.ndarray, n_bins: int):
        if idx.size == 0:
            return
        nb = np.bincount(idx, minlength=n_bins).astype(float)
        sb = np.bincount(idx, x, minlength=n_bins)
        with np.errstate(invalid="ignore", divide="ignore"):
            mb = np.where(nb > 0, sb / nb, 0.0)
        m2b = np.bincount(idx, (x - mb[idx]) ** 2, minlength=n_bins)
        self.combine(nb, mb, m2b)

    def combine(self, nb, mb, m2b):
        """Chan, Golub & LeVeque's parallel update: exact, order-independent up to rounding."""
        na = self.n
        n = na + nb
        delta = mb - self.mean
        with np.errstate(invalid="ignore", divide="ignore"):
            frac = np.where(n > 0, nb / n, 0.0)
            self.m2 = self.m2 + m2b + np.where(n > 0, delta**2 * na * nb / n, 0.0)
        self.mean = self.mean + delta * frac
        self.n = n

    def merge(self, other: _Moments):
        self.combine(other.n, other.mean, other.m2)

    def std(self) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.n > 1, np.sqrt(self.m2 / np.maximum(self.n - 1, 1)), np.nan)

    def mean_or_nan(self) -> np.ndarray:
        return np.where(self.n > 0, self.mean, np.nan)

    def copy(self) -> _Moments:
        c = _Moments(len(self.n))
        c.n, c.mean, c.m2 = self.n.copy(), self.mean.copy(), self.m2.copy()
        return c


@dataclass
class Profile:
    """Time-averaged velocity profile in Sigma, one row per ``z`` bin (SI units).

    ``vx_m_s`` is the mean over all valid vectors in the bin, ``vx_std_m_s`` their standard
    deviation (ddof = 1: the fluctuations), ``vx_sem_m_s`` the standard error of the mean from
    block means (see the module's docstring), ``n`` the number of vectors. ``vz_*`` are the same
    for the normal component, which should average to ~0 in Sigma (a check of θ and of the PIV).
    """

    z_m: np.ndarray
    vx_m_s: np.ndarray
    vx_std_m_s: np.ndarray
    vx_sem_m_s: np.ndarray
    n: np.ndarray
    vz_m_s: np.ndarray
    vz_std_m_s: np.ndarray
    vz_sem_m_s: np.ndarray
    n_blocks: np.ndarray
    z_edges_m: np.ndarray
    n_vectors_offered: int = 0
    n_vectors_valid: int = 0
    n_pairs: int = 0
    attrs: dict = field(default_factory=dict)

    @property
    def valid_fraction(self) -> float:
        """Valid vectors among those PIV returned inside Sigma and the bins."""
        return self.n_vectors_valid / self.n_vectors_offered if self.n_vectors_offered else 0.0

    def to_frame(self):
        """pandas DataFrame; first the columns of ``profile.csv``: z_m, vx_m_s, vx_std_m_s,
        vx_sem_m_s, n; then vz_m_s, vz_std_m_s, vz_sem_m_s, n_blocks, z_lo_m, z_hi_m."""
        import pandas as pd

        return pd.DataFrame(
            {
                "z_m": self.z_m,
                "vx_m_s": self.vx_m_s,
                "vx_std_m_s": self.vx_std_m_s,
                "vx_sem_m_s": self.vx_sem_m_s,
                "n": self.n.astype(np.int64),
                "vz_m_s": self.vz_m_s,
                "vz_std_m_s": self.vz_std_m_s,
                "vz_sem_m_s": self.vz_sem_m_s,
                "n_blocks": self.n_blocks.astype(np.int64),
                "z_lo_m": self.z_edges_m[:-1],
                "z_hi_m": self.z_edges_m[1:],
            }
        )

    def to_xarray(self):
        """xarray Dataset on the coordinate ``z_m`` (bin centres), every variable with units."""
        import xarray as xr

        units = {
            "vx_m_s": ("m s-1", "mean v_x (downhill) in Sigma"),
            "vx_std_m_s": ("m s-1", "standard deviation of v_x (vectors)"),
            "vx_sem_m_s": ("m s-1", "standard error of the mean v_x (block means)"),
            "n": ("1", "number of valid vectors"),
            "vz_m_s": ("m s-1", "mean v_z (normal to the surface)"),
            "vz_std_m_s": ("m s-1", "standard deviation of v_z"),
            "vz_sem_m_s": ("m s-1", "standard error of the mean v_z"),
            "n_blocks": ("1", "number of blocks of pairs with data"),
        }
        data = {}
        for name, (unit, desc) in units.items():
            data[name] = xr.Variable(
                ("z_m",), getattr(self, name), {"units": unit, "long_name": desc}
            )
        data["z_lo_m"] = xr.Variable(("z_m",), self.z_edges_m[:-1], {"units": "m"})
        data["z_hi_m"] = xr.Variable(("z_m",), self.z_edges_m[1:], {"units": "m"})
        ds = xr.Dataset(
            data,
            coords={"z_m": ("z_m", self.z_m, {"units": "m", "long_name": "height above the wall"})},
        )
        ds.attrs.update(
            {
                "n_vectors_offered": int(self.n_vectors_offered),
                "n_vectors_valid": int(self.n_vectors_valid),
                "n_pairs": int(self.n_pairs),
                **{k: v for k, v in self.attrs.items() if np.isscalar(v) or isinstance(v, str)},
            }
        )
        return ds


class ProfileAccumulator:
    """Streaming per-bin statistics of the vectors in Sigma; constant memory.

    Parameters
    ----------
    z_edges_m : 1-D array
        Bin edges in ``z`` (e.g. :func:`bin_edges`); vectors outside them are not counted.
    slice_half_width_m : float
        Vectors with ``|x_s|`` beyond this are not in Sigma and are ignored.
    block_pairs : int
        Consecutive pairs per block for the standard error (see the module's docstring).
    """

    def __init__(self, z_edges_m, slice_half_width_m: float, *, block_pairs: int = 1):
        edges = np.asarray(z_edges_m, dtype=float)
        if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0):
            raise InputError("z_edges_m must be at least two increasing edges")
        if slice_half_width_m <= 0 or block_pairs < 1:
            raise InputError("slice_half_width_m must be > 0 and block_pairs >= 1")
        self.z_edges_m = edges
        self.slice_half_width_m = float(slice_half_width_m)
        self.block_pairs = int(block_pairs)
        nb = edges.size - 1
        self._vx = _Moments(nb)
        self._vz = _Moments(nb)
        self._bx = _Moments(nb)  # statistics of block means
        self._bz = _Moments(nb)
        self._block_sx = np.zeros(nb)
        self._block_sz = np.zeros(nb)
        self._block_n = np.zeros(nb)
        self._block_pairs_seen = 0
        self.n_vectors_offered = 0
        self.n_vectors_valid = 0
        self.n_pairs = 0

    @property
    def n_bins(self) -> int:
        return self.z_edges_m.size - 1

    def add(self, field) -> ProfileAccumulator:
        """Add one pair's vectors (a SliceField: ``x_s_m, z_m, vx_m_s, vz_m_s, valid``)."""
        x = np.asarray(field.x_s_m, dtype=float)
        z = np.asarray(field.z_m, dtype=float)
        vx = np.asarray(field.vx_m_s, dtype=float)
        vz = np.asarray(field.vz_m_s, dtype=float)
        valid = np.asarray(field.valid, dtype=bool)
        idx = np.searchsorted(self.z_edges_m, z, side="right") - 1
        # a vector exactly on the surface belongs to the top bin
        idx = np.where(z == self.z_edges_m[-1], self.n_bins - 1, idx)
        inside = (np.abs(x) <= self.slice_half_width_m) & (idx >= 0) & (idx < self.n_bins)
        ok = inside & valid & np.isfinite(vx) & np.isfinite(vz)
        self.n_vectors_offered += int(inside.sum())
        self.n_vectors_valid += int(ok.sum())
        self.n_pairs += 1
        i = idx[ok]
        self._vx.add_batch(i, vx[ok], self.n_bins)
        self._vz.add_batch(i, vz[ok], self.n_bins)
        self._block_sx += np.bincount(i, vx[ok], minlength=self.n_bins)
        self._block_sz += np.bincount(i, vz[ok], minlength=self.n_bins)
        self._block_n += np.bincount(i, minlength=self.n_bins)
        self._block_pairs_seen += 1
        if self._block_pairs_seen >= self.block_pairs:
            self._flush_block()
        return self

    def _flush_block(self):
        has = self._block_n > 0
        if has.any():
            one = has.astype(float)
            with np.errstate(invalid="ignore", divide="ignore"):
                mx = np.where(has, self._block_sx / self._block_n, 0.0)
                mz = np.where(has, self._block_sz / self._block_n, 0.0)
            self._bx.combine(one, mx, np.zeros(self.n_bins))
            self._bz.combine(one, mz, np.zeros(self.n_bins))
        self._block_sx[:] = 0.0
        self._block_sz[:] = 0.0
        self._block_n[:] = 0.0
        self._block_pairs_seen = 0

    def merge(self, other: ProfileAccumulator) -> ProfileAccumulator:
        """Combine another accumulator (same bins and slice) into this one, in place.

        Pending partial blocks are closed first, so merging chunks of a video gives the serial
        means and standard deviations up to rounding (the block means differ only where a block
        straddles a chunk boundary).
        """
        if not (
            np.array_equal(self.z_edges_m, other.z_edges_m)
            and self.slice_half_width_m == other.slice_half_width_m
        ):
            raise InputError("cannot merge profile accumulators with different bins or slices")
        self._flush_block()
        other = other.copy()
        other._flush_block()
        for mine, theirs in (
            (self._vx, other._vx),
            (self._vz, other._vz),
            (self._bx, other._bx),
            (self._bz, other._bz),
        ):
            mine.merge(theirs)
        self.n_vectors_offered += other.n_vectors_offered
        self.n_vectors_valid += other.n_vectors_valid
        self.n_pairs += other.n_pairs
        return self

    def copy(self) -> ProfileAccumulator:
        c = ProfileAccumulator(
            self.z_edges_m, self.slice_half_width_m, block_pairs=self.block_pairs
        )
        c._vx, c._vz, c._bx, c._bz = (
            self._vx.copy(),
            self._vz.copy(),
            self._bx.copy(),
            self._bz.copy(),
        )
        c._block_sx = self._block_sx.copy()
        c._block_sz = self._block_sz.copy()
        c._block_n = self._block_n.copy()
        c._block_pairs_seen = self._block_pairs_seen
        c.n_vectors_offered = self.n_vectors_offered
        c.n_vectors_valid = self.n_vectors_valid
        c.n_pairs = self.n_pairs
        return c

    def result(self) -> Profile:
        """The profile so far (a partial block counts as a block; the accumulator is unchanged)."""
        acc = self.copy()
        acc._flush_block()
        with np.errstate(invalid="ignore", divide="ignore"):
            nbk = acc._bx.n
            sem_x = np.where(nbk > 1, acc._bx.std() / np.sqrt(nbk), np.nan)
            sem_z = np.where(nbk > 1, acc._bz.std() / np.sqrt(nbk), np.nan)
        e = self.z_edges_m
        return Profile(
            z_m=0.5 * (e[:-1] + e[1:]),
            vx_m_s=acc._vx.mean_or_nan(),
            vx_std_m_s=acc._vx.std(),
            vx_sem_m_s=sem_x,
            n=acc._vx.n.copy(),
            vz_m_s=acc._vz.mean_or_nan(),
            vz_std_m_s=acc._vz.std(),
            vz_sem_m_s=sem_z,
            n_blocks=nbk.copy(),
            z_edges_m=e.copy(),
            n_vectors_offered=acc.n_vectors_offered,
            n_vectors_valid=acc.n_vectors_valid,
            n_pairs=acc.n_pairs,
            attrs={"block_pairs": self.block_pairs, "slice_half_width_m": self.slice_half_width_m},
        )


# ----------------------------------------------------------------------------- repeats


def mean_with_spread(values) -> tuple[float, float, float, int]:
    """Mean, standard deviation (ddof = 1), standard error and count of repeated values
    (e.g. θ or H of the repeats). NaN are ignored; std and sem are NaN for a single value."""
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v)]
    n = int(v.size)
    if n == 0:
        return float("nan"), float("nan"), float("nan"), 0
    sd = float(np.std(v, ddof=1)) if n > 1 else float("nan")
    return float(v.mean()), sd, sd / np.sqrt(n) if n > 1 else float("nan"), n


def combine_repeats(profiles) -> Profile:
    """One profile from the profiles of repeated videos of one condition.

    The mean is the plain mean of the repeats' means (each video counts once); its uncertainty
    is the spread between repeats: ``vx_std_m_s`` = their standard deviation (ddof = 1) and
    ``vx_sem_m_s`` = std / √(number of repeats with data in the bin). ``n`` sums the vectors.
    With a single repeat its own profile is returned unchanged. Repeats must share their z bins
    up to empty ones on top (see :func:`pad_bins`): otherwise :class:`InputError`.
    """
    profiles = list(profiles)
    if not profiles:
        raise InputError("no profile to combine")
    if len(profiles) == 1:
        return profiles[0]
    # bins start at the wall with one step, so grids of drums a little apart in size differ only
    # by empty bins on top: pad them to the longest
    e0 = np.asarray(max((p.z_edges_m for p in profiles), key=len), dtype=float)
    for p in profiles:
        e = np.asarray(p.z_edges_m, dtype=float)
        if not np.allclose(e, e0[: e.size], rtol=1e-6, atol=1e-12):
            raise InputError(
                "repeats have different z bins (different bin size or origin); "
                "they cannot be averaged bin by bin"
            )
    profiles = [pad_bins(p, e0) for p in profiles]
    vx = np.vstack([p.vx_m_s for p in profiles])
    vz = np.vstack([p.vz_m_s for p in profiles])
    k = np.isfinite(vx).sum(axis=0)
    import warnings

    with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        mx = np.nanmean(vx, axis=0)
        mz = np.nanmean(vz, axis=0)
        sx = np.where(k > 1, np.nanstd(vx, axis=0, ddof=1), np.nan)
        sz = np.where(k > 1, np.nanstd(vz, axis=0, ddof=1), np.nan)
    return Profile(
        z_m=profiles[0].z_m.copy(),
        vx_m_s=mx,
        vx_std_m_s=sx,
        vx_sem_m_s=sx / np.sqrt(np.maximum(k, 1)),
        n=np.sum([p.n for p in profiles], axis=0),
        vz_m_s=mz,
        vz_std_m_s=sz,
        vz_sem_m_s=sz / np.sqrt(np.maximum(k, 1)),
        n_blocks=k.astype(float),
        z_edges_m=e0.copy(),
        n_vectors_offered=sum(p.n_vectors_offered for p in profiles),
        n_vectors_valid=sum(p.n_vectors_valid for p in profiles),
        n_pairs=sum(p.n_pairs for p in profiles),
        attrs={"n_repeats": len(profiles), "uncertainty": "spread between repeats"},
    )


def _per_bin_fields(profile: Profile):
    n_bins = len(profile.z_m)
    for f in dataclasses.fields(profile):
        v = getattr(profile, f.name)
        if f.name != "z_edges_m" and isinstance(v, np.ndarray) and v.shape[:1] == (n_bins,):
            yield f.name, v


def pad_bins(profile: Profile, z_edges_m) -> Profile:
    """The profile on ``z_edges_m``, a longer grid whose first edges are the profile's own.

    The added bins on top are empty (NaN means, ``n = 0``), so no data moves.
    """
    edges = np.asarray(z_edges_m, dtype=float)
    nb, m = len(profile.z_m), len(edges) - 1 - len(profile.z_m)
    if m <= 0:
        return profile
    centres = 0.5 * (edges[1:] + edges[:-1])
    kw = {"z_edges_m": edges.copy()}
    for name, v in _per_bin_fields(profile):
        if name == "z_m":
            kw[name] = np.concatenate([np.asarray(v, dtype=float), centres[nb:]])
        else:
            fill = 0 if (name in ("n", "n_blocks") or v.dtype.kind in "iu") else np.nan
            kw[name] = np.concatenate([v, np.full(m, fill, dtype=v.dtype)])
    return dataclasses.replace(profile, **kw)


def trim_empty_bins(profile: Profile) -> Profile:
    """The profile without the empty bins below its first and above its last filled bin."""
    filled = np.flatnonzero(np.asarray(profile.n) > 0)
    if filled.size == 0:
        return profile
    lo, hi = int(filled[0]), int(filled[-1]) + 1
    kw = {name: v[lo:hi] for name, v in _per_bin_fields(profile)}
    kw["z_edges_m"] = np.asarray(profile.z_edges_m)[lo : hi + 1]
    return dataclasses.replace(profile, **kw)


# ----------------------------------------------------------------------------- checks


def check_profile(
    profile: Profile, *, min_valid_fraction: float = 0.3, min_filled_fraction: float = 0.5
) -> Profile:
    """Raise :class:`InputError` when PIV found too little to make a profile; else return it.

    Parameters
    ----------
    min_valid_fraction : float
        Least fraction of the vectors PIV returned in Sigma that passed the validation.
    min_filled_fraction : float
        Least fraction of the z bins holding at least one valid vector.
    """
    if profile.n_pairs == 0 or profile.n_vectors_offered == 0:
        raise InputError(
            "PIV returned no vector in the slice: no frame pair was analysed, or the bed under "
            "the detected surface is empty"
        )
    vf = profile.valid_fraction
    if vf < min_valid_fraction:
        raise InputError(
            f"PIV found valid vectors for only {100 * vf:.0f} % of the windows in the slice "
            f"(needs {100 * min_valid_fraction:.0f} %): the grains may be too blurred, too dark "
            "or moving too far between the frames of a pair (try a smaller --pair-gap)"
        )
    filled = float(np.mean(profile.n > 0))
    if filled < min_filled_fraction:
        raise InputError(
            f"only {100 * filled:.0f} % of the z bins hold a valid PIV vector "
            f"(needs {100 * min_filled_fraction:.0f} %)"
        )
    return profile
