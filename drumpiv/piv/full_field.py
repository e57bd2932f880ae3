"""The whole-bed velocity field (``analyze --full-field``): per pair to netCDF, and its mean.

``measure_slice`` reads only the strip around Sigma. With ``--full-field`` every Nth PIV pair is
also interrogated over the whole bed, with the same masked window-deformation multipass
(:func:`drumpiv.piv.strip._multipass`: FFT predictor, then the normalised and Padfield's masked NCC,
validation and replacement per pass), on a fixed grid in the **drum frame**:

1. Each frame is resampled once onto a grid of drum-frame pixels (``X`` right, ``Y`` up, the
   scale of the calibration), whose map to the image is built from ``DrumFrame.to_image`` (one
   ``cv2.warpAffine``). For a level camera and a circular rim the map is a whole-pixel shift
   (an exact copy); for a rolled camera or an elliptic rim it is the one bilinear resampling the
   strip also does. Grid displacements are then drum-frame displacements, and the output's
   ``x``, ``y`` are 1-D coordinates in metres (pivpy's layout) whatever the camera's roll.
2. Bed mask per pair: inside the rim (``wall_margin_px``), below that pair's surface line
   (``surface_margin_px``), inside the image, and not in the user's ``--mask`` (resampled with
   :func:`drumpiv.camera.mask.warp_mask`).
3. Windows: square (PIVlab/OpenPIV users read a whole field on square windows). If the
   ``[piv]`` windows are square they are used as given; otherwise ``L x L`` then
   ``L/2 x L/2`` with ``L`` the longer side of the first Sigma window (64 then 32 px for grains
   of up to 20 px), 50 % overlap. Validation: the normalised median test on the field itself
   (no row/column polish: the rows of this grid are not lines of constant ``z``).
4. Output per pair, on the last pass's nodes: ``u, v`` (m/s, drum frame, ``Y`` up), ``valid``
   (int8); ``u = v = NaN`` where no valid vector was measured (outside the bed, rejected).
   Chunks write their pairs to temporary ``.npz`` files; :func:`write_full_field` appends them
   to ``full_field.nc`` one chunk at a time (memory flat in the video's length).

The time-averaged field (:class:`MeanField`: per node sum and count of the valid vectors) is
merged over chunks like the profile accumulator and goes to ``analysis.nc`` and the figure.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import tempfile
import weakref
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from drumpiv.camera.drum_frame import DrumFrame, surface_coordinates
from drumpiv.errors import InputError

__all__ = [
    "FullFieldGrid",
    "make_grid",
    "full_field_windows",
    "measure_full_field",
    "MeanField",
    "FullFieldTask",
    "FullFieldResult",
    "write_full_field",
    "mean_dataset",
    "to_pivpy",
]


def full_field_windows(settings, grain_px: float):
    """PIV settings of the whole-bed passes: the ``[piv]`` settings with square windows.

    Square ``[piv]`` windows are kept; otherwise ``L x L`` then ``L/2 x L/2`` (``L`` = the longer
    side of the first resolved window), 50 % overlap.
    """
    s = settings.resolved(grain_px)
    if all(h == w for h, w in s.window_sizes):
        return s
    L = int(max(s.window_sizes[0]))
    ws = ((L, L), (L // 2, L // 2))
    ov = tuple((a // 2, b // 2) for a, b in ws)
    return dataclasses.replace(s, window_sizes=ws, overlaps=ov)


@dataclass(frozen=True)
class FullFieldGrid:
    """The fixed drum-frame grid of one video (resampling, window layouts, node coordinates).

    Attributes
    ----------
    M : (2, 3) array
        Grid pixel ``(col, row)`` -> image pixel ``(x, y)`` (``cv2.warpAffine``'s inverse map).
    shape : (int, int)
        ``(rows, cols)`` of the resampled grid.
    X0_m, Y0_m : float
        Drum-frame position of grid pixel ``(0, 0)``; column ``j`` is at ``X0 + j m_per_px``,
        row ``i`` at ``Y0 - i m_per_px``.
    m_per_px : float
    settings : drumpiv.piv.strip.PIVSettings
        The whole-bed passes (square windows, resolved).
    layouts : list
        Per pass ``(tops, lefts)`` of the windows.
    x_m, y_m : 1-D arrays
        Drum-frame coordinates of the last pass's nodes (``y_m`` decreasing: row order).
    x_px, y_px : 2-D arrays (y, x)
        Image pixels of the nodes.
    """

    M: np.ndarray
    shape: tuple
    X0_m: float
    Y0_m: float
    m_per_px: float
    settings: object
    layouts: list
    x_m: np.ndarray
    y_m: np.ndarray
    x_px: np.ndarray
    y_px: np.ndarray
    node_cols: np.ndarray = field(repr=False, default=None)
    node_rows: np.ndarray = field(repr=False, default=None)
    scale: float = 1.0  # grid pixels per image pixel (< 1 for grains beyond strip_grain_px)


def make_grid(drum: DrumFrame, frame_shape, piv_settings, grain_px: float) -> FullFieldGrid:
    """The drum-frame grid covering the drum (and the first windows' reach) for one video.

    Grains larger than ``strip_grain_px`` image pixels are measured on a coarser grid, as the
    slice Sigma is (:func:`drumpiv.piv.strip.strip_scale`): the PIV's pixel constants were set on
    15-30 px grains.
    """
    from drumpiv.piv.strip import _regular_centres, strip_scale

    scale = strip_scale(piv_settings, grain_px)  # grid pixels per image pixel (<= 1)
    s = full_field_windows(piv_settings, scale * grain_px)
    mpp = drum.m_per_px / scale
    cx, cy = drum.center_px[0] * scale, drum.center_px[1] * scale
    reach = drum.radius_px * scale + 2 + s.strip_margin_px
    # grid pixel (0, 0) on a whole (scaled) image pixel, so that a level camera's map is a
    # pure shift
    x_lo = math.floor(cx - reach)
    y_lo = math.floor(cy - reach)
    X0 = (x_lo - cx) * mpp
    Y0 = (cy - y_lo) * mpp
    n = int(math.ceil(2 * reach)) + 2
    p0 = np.array(drum.to_image(X0, Y0), dtype=float)
    p1 = np.array(drum.to_image(X0 + mpp, Y0), dtype=float)
    p2 = np.array(drum.to_image(X0, Y0 - mpp), dtype=float)
    M = np.column_stack([p1 - p0, p2 - p0, p0])
    layouts = []
    for (h, w), (oh, ow) in zip(s.window_sizes, s.overlaps, strict=True):
        tops = _regular_centres(n, h, h - oh)
        lefts = _regular_centres(n, w, w - ow)
        if len(tops) == 0 or len(lefts) == 0:
            raise InputError(f"the drum ({n} px) is smaller than the {h}x{w} window")
        layouts.append((tops, lefts))
    (h, w), (tops, lefts) = s.window_sizes[-1], layouts[-1]
    cols = lefts + (w - 1) / 2.0
    rows = tops + (h - 1) / 2.0
    x_m = X0 + cols * mpp
    y_m = Y0 - rows * mpp
    xp, yp = drum.to_image(x_m[None, :], y_m[:, None])
    return FullFieldGrid(
        M, (n, n), X0, Y0, mpp, s, layouts, x_m, y_m,
        np.broadcast_to(xp, (len(rows), len(cols))).copy(),
        np.broadcast_to(yp, (len(rows), len(cols))).copy(),
        cols, rows, float(scale),
    )


def _resample(img: np.ndarray, grid: FullFieldGrid, flag: int) -> np.ndarray:
    from drumpiv.piv.strip import _area_presample

    src = img if img.dtype in (np.uint8, np.float32) else img.astype(np.float32)
    n_rows, n_cols = grid.shape
    (src,), M = _area_presample([src], grid.M, (n_cols, n_rows), grid.scale)
    return cv2.warpAffine(
        src, M, (n_cols, n_rows), flags=flag | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
    ).astype(np.float32)


@lru_cache(maxsize=8)
def _static_bed(M_bytes, shape, X0, Y0, mpp, r_in_m, frame_shape):
    """Grid pixels inside the rim and inside the image: the same for every pair of a video."""
    n_rows, n_cols = shape
    M = np.frombuffer(M_bytes).reshape(2, 3)
    X = (X0 + np.arange(n_cols) * mpp)[None, :]
    Y = (Y0 - np.arange(n_rows) * mpp)[:, None]
    mask = X**2 + Y**2 <= r_in_m**2
    jj, ii = np.meshgrid(np.arange(n_cols, dtype=float), np.arange(n_rows, dtype=float))
    xi = M[0, 0] * jj + M[0, 1] * ii + M[0, 2]
    yi = M[1, 0] * jj + M[1, 1] * ii + M[1, 2]
    ny, nx = frame_shape
    mask &= (xi >= 0) & (yi >= 0) & (xi <= nx - 1) & (yi <= ny - 1)
    mask.setflags(write=False)
    return mask


def bed_mask(grid: FullFieldGrid, drum: DrumFrame, frame_shape, *, theta_rad, rotation, c_m,
             excluded=None) -> np.ndarray:
    """Grid pixels in the bed for one pair (uint8 1 = bed): inside the rim and the image,
    below the pair's surface line, not excluded by the user's mask."""
    s = grid.settings
    n_rows, n_cols = grid.shape
    mpp = grid.m_per_px
    static = _static_bed(
        np.ascontiguousarray(grid.M, dtype=float).tobytes(), tuple(grid.shape),
        grid.X0_m, grid.Y0_m, mpp, (drum.radius_px - s.wall_margin_px) * mpp,
        tuple(frame_shape[:2]),
    )
    X = (grid.X0_m + np.arange(n_cols) * mpp)[None, :]
    Y = (grid.Y0_m - np.arange(n_rows) * mpp)[:, None]
    _, z = surface_coordinates(X, Y, theta_rad, rotation, drum.radius_m)
    mask = static & (z <= drum.radius_m - c_m - s.surface_margin_px * mpp)
    if excluded is not None:
        from drumpiv.camera.mask import warp_mask

        mask &= ~warp_mask(excluded, grid.M, (n_cols, n_rows))
    return mask.astype(np.uint8)


def measure_full_field(
    frame_a, frame_b, *, grid: FullFieldGrid, drum: DrumFrame, theta_rad: float, rotation: str,
    c_m: float, dt_s: float, excluded=None,
):
    """Whole-bed vectors of one pair on the grid's nodes, drum frame.

    Parameters
    ----------
    frame_a, frame_b : 2-D arrays
        Grey frames, ``dt_s`` apart.
    grid : FullFieldGrid
        From :func:`make_grid` for this video.
    drum : DrumFrame
    theta_rad, rotation, c_m : float, str, float
        The pair's surface line (as :func:`drumpiv.piv.strip.measure_slice`).
    dt_s : float
    excluded : 2-D bool array, optional
        The user's mask (True = excluded).

    Returns
    -------
    u_m_s, v_m_s : 2-D arrays (y, x)
        Drum-frame velocity (``v`` up), NaN where no valid vector.
    valid : 2-D bool array
    """
    from drumpiv.piv.strip import _bound, _multipass

    s = grid.settings
    flag = cv2.INTER_CUBIC if s.interpolation == "cubic" else cv2.INTER_LINEAR
    a = _resample(np.asarray(frame_a), grid, flag)
    b = _resample(np.asarray(frame_b), grid, flag)
    m = bed_mask(grid, drum, np.shape(frame_a), theta_rad=theta_rad, rotation=rotation,
                 c_m=c_m, excluded=excluded)
    (r0, r1, c0, c1), layouts, (i0, j0) = _crop(grid, m)
    node_shape = (len(grid.y_m), len(grid.x_m))
    u = np.full(node_shape, np.nan)
    v = np.full(node_shape, np.nan)
    ok = np.zeros(node_shape, dtype=bool)
    if layouts is None:  # no bed in this pair
        return u, v, ok
    fld = _multipass(
        np.ascontiguousarray(a[r0:r1, c0:c1]), np.ascontiguousarray(b[r0:r1, c0:c1]),
        np.ascontiguousarray(m[r0:r1, c0:c1]), s, layouts, _bound(s, dt_s / grid.m_per_px),
    )
    good = fld.valid & fld.in_bed & np.isfinite(fld.u_px) & np.isfinite(fld.v_px)
    k = grid.m_per_px / dt_s
    sl = (slice(i0, i0 + good.shape[0]), slice(j0, j0 + good.shape[1]))
    ok[sl] = good
    # grid columns run along +X and rows along -Y: grid displacements are drum-frame ones
    u[sl] = np.where(good, fld.u_px * k, np.nan)
    v[sl] = np.where(good, -fld.v_px * k, np.nan)
    return u, v, ok


def _crop(grid: FullFieldGrid, mask: np.ndarray):
    """The part of the grid a pair's bed needs, on the windows' common step.

    Windows that cannot hold ``mask_threshold`` of bed are skipped by the multipass anyway; the
    crop also spares their deformation and integral images (the empty upper drum is about half
    of the grid). The crop starts on a multiple of every pass's step, so its windows are the
    grid's own and its nodes a block of the grid's nodes.
    """
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return (0, 0, 0, 0), None, (0, 0)
    s = grid.settings
    steps_y = [h - oh for (h, _), (oh, _) in zip(s.window_sizes, s.overlaps, strict=True)]
    steps_x = [w - ow for (_, w), (_, ow) in zip(s.window_sizes, s.overlaps, strict=True)]
    hmax = max(h for h, _ in s.window_sizes)
    wmax = max(w for _, w in s.window_sizes)
    Sy, Sx = math.lcm(*steps_y), math.lcm(*steps_x)
    r0 = max(0, (rows[0] - hmax) // Sy * Sy)
    c0 = max(0, (cols[0] - wmax) // Sx * Sx)
    r1 = min(grid.shape[0], rows[-1] + hmax + 1)
    c1 = min(grid.shape[1], cols[-1] + wmax + 1)
    layouts = []
    for (h, w), (tops, lefts) in zip(s.window_sizes, grid.layouts, strict=True):
        t = tops[(tops >= r0) & (tops + h <= r1)] - r0
        lf = lefts[(lefts >= c0) & (lefts + w <= c1)] - c0
        if len(t) == 0 or len(lf) == 0:
            return (0, 0, 0, 0), None, (0, 0)
        layouts.append((t, lf))
    i0 = int(np.searchsorted(grid.layouts[-1][0], r0 + layouts[-1][0][0]))
    j0 = int(np.searchsorted(grid.layouts[-1][1], c0 + layouts[-1][1][0]))
    return (r0, r1, c0, c1), layouts, (i0, j0)


@dataclass
class MeanField:
    """Streaming time average of the valid vectors per node (sums; merged in chunk order)."""

    u_sum: np.ndarray
    v_sum: np.ndarray
    n: np.ndarray
    frame_sum: np.ndarray | None = None  # sum of the pairs' first frames (the figure's picture)
    n_frames: int = 0

    @classmethod
    def empty(cls, node_shape) -> MeanField:
        z = np.zeros(node_shape)
        return cls(z.copy(), z.copy(), np.zeros(node_shape, dtype=np.int64))

    def add(self, u, v, valid, frame=None) -> None:
        self.u_sum += np.where(valid, u, 0.0)
        self.v_sum += np.where(valid, v, 0.0)
        self.n += valid
        if frame is not None:
            f = np.asarray(frame, dtype=np.float64)
            self.frame_sum = f.copy() if self.frame_sum is None else self.frame_sum + f
            self.n_frames += 1

    def merge(self, other: MeanField) -> None:
        self.u_sum += other.u_sum
        self.v_sum += other.v_sum
        self.n += other.n
        if other.frame_sum is not None:
            mine = self.frame_sum
            self.frame_sum = other.frame_sum.copy() if mine is None else mine + other.frame_sum
            self.n_frames += other.n_frames

    def mean(self):
        """``(u_mean, v_mean)`` in m/s, NaN where no valid vector."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return (np.where(self.n > 0, self.u_sum / self.n, np.nan),
                    np.where(self.n > 0, self.v_sum / self.n, np.nan))

    @property
    def mean_frame(self):
        return None if self.frame_sum is None else self.frame_sum / max(self.n_frames, 1)


@dataclass
class FullFieldTask:
    """What a chunk worker needs to measure the full field (picklable)."""

    grid: FullFieldGrid
    every: int  # every Nth pair of the selection
    origin: int  # frame index of the selection's first pair
    stride: int  # frames between pair starts
    folder: str  # where the chunk files go

    @classmethod
    def for_video(cls, drum, frame_shape, piv_settings, d_m, every, *, origin, stride):
        """The task of one video: its grid, and a fresh temporary folder for the chunk files."""
        grid = make_grid(drum, frame_shape, piv_settings, d_m / drum.m_per_px)
        return cls(grid, int(every), int(origin), int(stride), new_folder())

    def wants(self, first_frame: int) -> bool:
        return ((first_frame - self.origin) // self.stride) % self.every == 0


class ChunkWriter:
    """One chunk's pairs, kept until the chunk ends, then written to one ``.npz`` file.

    A chunk holds at most ~300 pairs, so memory stays bounded by the chunk size, not the video.
    """

    def __init__(self, task: FullFieldTask, index: int):
        self.task = task
        self.path = Path(task.folder) / f"chunk_{index:06d}.npz"
        self.u, self.v, self.valid, self.time, self.frame = [], [], [], [], []
        self.mean = MeanField.empty((len(task.grid.y_m), len(task.grid.x_m)))
        self.seconds = 0.0

    def measure(self, frame_a, frame_b, frame_index, time_s, drum, theta_rad, rotation, c_m,
                dt_s, excluded=None) -> None:
        """Measure one pair over the whole bed and keep it (timed: run.json reports it)."""
        import time

        t0 = time.perf_counter()
        u, v, ok = measure_full_field(
            frame_a, frame_b, grid=self.task.grid, drum=drum, theta_rad=theta_rad,
            rotation=rotation, c_m=c_m, dt_s=dt_s, excluded=excluded,
        )
        self.add(frame_index, time_s, u, v, ok, frame_a)
        self.seconds += time.perf_counter() - t0

    def add(self, frame_index: int, time_s: float, u, v, valid, frame) -> None:
        self.u.append(u.astype(np.float32))
        self.v.append(v.astype(np.float32))
        self.valid.append(valid.astype(np.int8))
        self.time.append(float(time_s))
        self.frame.append(int(frame_index))
        self.mean.add(u, v, valid, frame)

    def close(self) -> ChunkPart:
        """Write the chunk's pairs (if any) and return what the parent merges."""
        path = None
        if self.time:
            np.savez(self.path, u=np.stack(self.u), v=np.stack(self.v),
                     valid=np.stack(self.valid), time=np.array(self.time),
                     frame=np.array(self.frame))
            path = str(self.path)
        return ChunkPart(path, len(self.time), self.mean, self.seconds)


@dataclass
class ChunkPart:
    """One chunk's share of the full field: its file, its pairs, its sums."""

    path: str | None
    n_pairs: int
    mean: MeanField
    seconds: float


def merge_parts(task: FullFieldTask, parts) -> FullFieldResult:
    """The chunks' parts, in chunk order, as one video's full field."""
    parts = [p for p in parts if p is not None]
    mean = MeanField.empty((len(task.grid.y_m), len(task.grid.x_m)))
    for p in parts:
        mean.merge(p.mean)
    return FullFieldResult(
        grid=task.grid,
        files=[p.path for p in parts if p.path],
        mean=mean,
        n_pairs=sum(p.n_pairs for p in parts),
        every=task.every,
        folder=task.folder,
        seconds=sum(p.seconds for p in parts),
    )


@dataclass
class FullFieldResult:
    """The full field of one video: grid, chunk files (temporary), mean field."""

    grid: FullFieldGrid
    files: list
    mean: MeanField
    n_pairs: int
    every: int
    folder: str
    seconds: float = 0.0


def new_folder() -> str:
    """A temporary folder for the chunk files, removed when the process exits."""
    path = tempfile.mkdtemp(prefix="drumpiv-full-field-")
    weakref.finalize(_KEEP, shutil.rmtree, path, True)
    return path


class _Anchor:
    pass


_KEEP = _Anchor()  # finalizers tied to the module's life: the folders go at interpreter exit

_CF = "CF-1.10"


def _coord_attrs(ds):
    ds["x"].attrs.update(units="m", long_name="drum-frame X (true horizontal, right)",
                         axis="X")
    ds["y"].attrs.update(units="m", long_name="drum-frame Y (up, against gravity)", axis="Y")
    ds["x_px"].attrs.update(units="1", long_name="image column of the node (pixels)")
    ds["y_px"].attrs.update(units="1", long_name="image row of the node (pixels, down)")


def _file_names(n_runs: int):
    """``full_field.nc`` for the first video, ``full_field_run{i}.nc`` for its repeats."""
    return ["full_field.nc"] + [f"full_field_run{i}.nc" for i in range(1, n_runs)]


def add_mean_fields(ds, full_fields):
    """``analysis.nc`` with the time-averaged full field of each video that has one.

    The first video's on ``x, y`` (``u_mean, v_mean, n_valid``), a repeat ``i``'s on
    ``x_run{i}, y_run{i}``. Unchanged when there is none.
    """
    for i, ff in enumerate(full_fields):
        if ff is None:
            continue
        suffix = "" if i == 0 else f"_run{i}"
        ds = ds.merge(mean_dataset(ff, suffix))
        ds.attrs[f"full_field_pairs{suffix}"] = int(ff.n_pairs)
    return ds


def summary(full_fields) -> list | None:
    """What run.json records of the full field, per video (None without --full-field)."""
    if not any(f is not None for f in full_fields):
        return None
    return [
        None if f is None else {
            "pairs": f.n_pairs,
            "every": f.every,
            "seconds": f.seconds,
            "seconds_per_pair": f.seconds / f.n_pairs if f.n_pairs else None,
            "grid": [len(f.grid.y_m), len(f.grid.x_m)],
            "window_sizes": [list(w) for w in f.grid.settings.window_sizes],
            "overlaps": [list(o) for o in f.grid.settings.overlaps],
        }
        for f in full_fields
    ]


def write_full_field(res: FullFieldResult, path: str | os.PathLike, *, attrs: dict | None = None):
    """Write ``full_field.nc``: dims ``pair, y, x``, one chunk file at a time.

    Variables ``u, v`` (m s-1, float32), ``valid`` (int8), ``time`` (s) and ``frame`` along
    ``pair``; coordinates ``x, y`` (m, drum frame) and ``x_px, y_px`` (image pixels of the
    nodes). CF-1.10 attributes. Read it with ``xarray.open_dataset``; for pivpy's layout see
    :func:`to_pivpy`.
    """
    import h5netcdf.legacyapi as nc

    from drumpiv.io import atomic_path

    g = res.grid
    with atomic_path(Path(path)) as tmp:
        with nc.Dataset(tmp, "w") as f:
            f.createDimension("pair", None)
            f.createDimension("y", len(g.y_m))
            f.createDimension("x", len(g.x_m))
            f.attrs.update({
                "Conventions": _CF,
                "title": "drumpiv whole-bed PIV field, one record per frame pair",
                "source": "drumpiv analyze --full-field",
                "full_field_every": int(res.every),
                "comment": "u, v in the drum frame (X right along the true horizontal, Y up, "
                "origin at the drum centre); NaN where no valid vector (outside the bed or "
                "rejected); x_px, y_px: image pixels of each node",
                **(attrs or {}),
            })
            for name, vals, long in (("x", g.x_m, "X"), ("y", g.y_m, "Y")):
                var = f.createVariable(name, "f8", (name,))
                var[:] = vals
                var.attrs.update({"units": "m", "long_name": f"drum-frame {long}",
                               "axis": long})
            for name, vals in (("x_px", g.x_px), ("y_px", g.y_px)):
                var = f.createVariable(name, "f8", ("y", "x"))
                var[:] = vals
                var.attrs.update(
                    {"units": "1", "long_name": f"image {name[0]} of the node, pixels"}
                )
            specs = {
                "u": ("f4", ("pair", "y", "x"), {"units": "m s-1", "long_name":
                      "velocity along drum-frame X", "standard_name": "x_velocity"}),
                "v": ("f4", ("pair", "y", "x"), {"units": "m s-1", "long_name":
                      "velocity along drum-frame Y (up)", "standard_name": "y_velocity"}),
                "valid": ("i1", ("pair", "y", "x"), {"units": "1", "long_name":
                          "1 = valid vector, 0 = none", "flag_values": np.array([0, 1], "i1"),
                          "flag_meanings": "no_vector valid"}),
                "time": ("f8", ("pair",), {"units": "s", "standard_name": "time",
                         "long_name": "time of the pair's first frame from the video's start"}),
                "frame": ("i8", ("pair",), {"units": "1", "long_name":
                          "video frame number of the pair's first image"}),
            }
            variables = {}
            for name, (dt, dims, at) in specs.items():
                kw = {"fill_value": np.float32(np.nan)} if name in ("u", "v") else {}
                variables[name] = f.createVariable(name, dt, dims, **kw)
                variables[name].attrs.update({**at, "coordinates": "x_px y_px"}
                                          if name in ("u", "v", "valid") else at)
            n = 0
            for file in res.files:
                with np.load(file) as part:
                    k = len(part["time"])
                    for name in specs:
                        variables[name][n : n + k] = part[name]
                n += k
    return Path(path)


def mean_dataset(res: FullFieldResult, suffix: str = ""):
    """The time-averaged field as an xarray Dataset (for ``analysis.nc``): ``u_mean, v_mean,
    n_valid`` on dims ``y{suffix}, x{suffix}``."""
    import xarray as xr

    g = res.grid
    um, vm = res.mean.mean()
    x, y = f"x{suffix}", f"y{suffix}"
    ds = xr.Dataset(coords={
        x: (x, g.x_m, {"units": "m", "long_name": "drum-frame X of the full-field nodes"}),
        y: (y, g.y_m, {"units": "m", "long_name": "drum-frame Y (up) of the full-field nodes"}),
    })
    ds[f"u_mean{suffix}"] = ((y, x), um, {"units": "m s-1", "long_name":
                             "time-averaged velocity along drum-frame X (valid vectors)"})
    ds[f"v_mean{suffix}"] = ((y, x), vm, {"units": "m s-1", "long_name":
                             "time-averaged velocity along drum-frame Y, up"})
    ds[f"n_valid{suffix}"] = ((y, x), res.mean.n.astype("int32"), {"units": "1", "long_name":
                              "number of valid vectors averaged"})
    return ds


def to_pivpy(ds):
    """``full_field.nc`` (as opened by xarray) in pivpy's layout: dims ``y, x, t``; ``u, v, chc``.

    pivpy's netCDF reader wants ``t`` as the frame dimension and ``chc`` as the validity flag;
    this renames (``pair`` -> ``t`` with the pair times, ``valid`` -> ``chc``) and builds the
    dataset with :func:`pivpy.schema.build_dataset` (units: m and m/s, ``delta_t`` unset).
    """
    from pivpy.schema import build_dataset

    u = np.transpose(np.asarray(ds["u"].values), (1, 2, 0))
    v = np.transpose(np.asarray(ds["v"].values), (1, 2, 0))
    chc = np.transpose(np.asarray(ds["valid"].values), (1, 2, 0)).astype(float)
    out = build_dataset(ds["x"].values, ds["y"].values, u, v, chc=chc, t=ds["time"].values)
    out["x"].attrs["units"] = out["y"].attrs["units"] = "m"
    out["u"].attrs["units"] = out["v"].attrs["units"] = "m/s"
    out["t"].attrs["units"] = "s"
    return out
