"""Existing PIV results (PIVlab, DaVis, OpenPIV, Insight) through the same Sigma, profile and fit.

Labs that already ran a PIV package can skip drumpiv's own PIV: the vector files are read with
:func:`pivpy.io.read_piv` (one file) or :func:`pivpy.io.read_directory` (a folder, one file per
frame pair), converted to SI in the drum frame, projected on the surface frame of
:mod:`drumpiv.camera.drum_frame`, cut to the slice Sigma and binned in z with the same streaming
accumulator
as ``analyze`` (:class:`drumpiv.piv.profile.ProfileAccumulator`). The result is a
:class:`drumpiv.pipeline.measure.VideoResult`, so repeats, the global k and the per-condition fits
of
``drumpiv batch`` apply unchanged: a manifest row whose ``video`` is a vector file or a folder of
them is imported instead of measured.

What a vector file does not say, the user gives (``[piv_import]`` table of the batch TOML, or the
keyword arguments of :func:`import_options`):

* the drum in the files' own coordinates: ``center = [x, y]`` and ``radius`` (position units), and
  which way ``y`` points (``y_axis = "down"`` for image coordinates, ``"up"`` for PIVlab/DaVis
  calibrated output);
* the units (``position_unit`` px|mm|m, ``velocity_unit`` px/frame|px/s|mm/s|m/s), read from the
  file header when it states them (Insight ``VARIABLES=``, DaVis ``#DaVis``), otherwise from
  pivpy's attributes. pivpy's own unit attributes are not reliable for every reader (its Insight
  reader labels mm/s velocities "mm", positions "pix"), hence the header is preferred;
* ``m_per_px`` and ``dt_s`` (time between the two images of a pair) when the files are in pixels;
* the surface angle: ``theta_deg`` (manifest column or config), or ``images`` (manifest column
  or config: the recording's image folder or video, in the pixel frame of the vectors), where
  the free surface is detected on up to 25 frames with
  :func:`drumpiv.surface.detect.detect_surface`,
  as ``analyze`` does. Without either, the surface line is fitted to the top edge of the valid
  vectors in each field. The surface height H always comes from that edge (the highest valid
  vector near Sigma plus half a grid step).

The imported run is assumed rolling (a vector file carries no time series of the surface);
the regime's ``reason`` says so.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from drumpiv.camera.drum_frame import DrumFrame, surface_coordinates, velocity_to_surface
from drumpiv.errors import InputError

__all__ = [
    "VECTOR_SUFFIXES",
    "ImportOptions",
    "ImportedRegime",
    "is_vector_source",
    "vector_files",
    "read_vector_fields",
    "header_units",
    "to_si",
    "slice_fields",
    "theta_from_images",
    "measure_vectors",
]

VECTOR_SUFFIXES = (".vec", ".txt", ".mat", ".vc7", ".set")
_POSITION_M = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}
_VELOCITY_M_S = {"m/s": 1.0, "mm/s": 1e-3, "cm/s": 1e-2}


def vector_files(path: str | os.PathLike) -> list[Path]:
    """The vector files of a file or a folder (sorted), empty when it holds none."""
    p = Path(path)
    if p.is_file():
        return [p] if p.suffix.lower() in VECTOR_SUFFIXES else []
    if p.is_dir():
        from drumpiv.camera.video import _natural_key

        # natural order (B2 before B10), as image folders are read: the files are a time series
        return sorted((f for f in p.iterdir()
                       if f.is_file() and f.suffix.lower() in VECTOR_SUFFIXES),
                      key=lambda f: _natural_key(f.name))
    return []


def is_vector_source(path: str | os.PathLike) -> bool:
    """True for a PIV vector file, or a folder whose files are vector files (not images)."""
    p = Path(path)
    if p.is_file():
        return p.suffix.lower() in VECTOR_SUFFIXES
    if p.is_dir():
        files = [f for f in p.iterdir() if f.is_file() and not f.name.startswith(".")]
        vec = vector_files(p)
        return bool(vec) and len(vec) >= 0.5 * len(files)
    return False


def header_units(path: str | os.PathLike) -> tuple[str | None, str | None]:
    """Position and velocity units stated in a vector file's header, when it states them.

    Reads Insight/Tecplot ``VARIABLES="X mm", "Y mm", "U m/s", ...`` and DaVis
    ``#DaVis ... "position" "mm" "position" "mm" "velocity" "m/s"`` headers.
    """
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096).decode("latin-1")
    except OSError:
        return None, None
    m = re.search(r'VARIABLES\s*=\s*"X\s+([^"]+)"\s*,\s*"Y\s+[^"]+"\s*,\s*"U\s+([^"]+)"', head)
    if m:
        return m.group(1).strip().lower(), m.group(2).strip().lower()
    m = re.search(r'#DaVis[^\n]*?"position"\s+"([^"]+)"\s+"position"\s+"[^"]+"\s+"velocity"\s+'
                  r'"([^"]+)"', head)
    if m:
        return m.group(1).strip().lower(), m.group(2).strip().lower()
    return None, None


def read_vector_fields(path: str | os.PathLike):
    """Read one vector file or a folder of them with pivpy; time along ``t``.

    Returns
    -------
    xarray.Dataset
        pivpy's dataset (``x, y, t`` coordinates; ``u, v`` and the validity flag ``chc``), with
        ``attrs["position_unit"]`` and ``attrs["velocity_unit"]`` from the header when it states
        them (None otherwise).

    Raises
    ------
    InputError
        No vector file, a format pivpy cannot read (e.g. DaVis .vc7 without ``lvpyio``).
    """
    from pivpy import io as pio

    files = vector_files(path)
    if not files:
        raise InputError(f"{path}: no PIV vector file ({', '.join(VECTOR_SUFFIXES)})")
    try:
        if len(files) == 1:
            ds = pio.read_piv(files[0])
        else:
            parts = [pio.read_piv(f, frame=i) for i, f in enumerate(files)]
            import xarray as xr

            ds = xr.concat(parts, dim="t")
    except ImportError as exc:
        raise InputError(f"{path}: cannot read these vector files: {exc}") from None
    except (ValueError, OSError, KeyError, IndexError) as exc:
        raise InputError(f"{path}: pivpy cannot read it as PIV vectors ({exc})") from None
    for ax in ("x", "y"):
        c = np.asarray(ds[ax], dtype=float)
        if ds.sizes[ax] > 1 and np.unique(c[np.isfinite(c)]).size < 2:
            # pivpy 0.4 reads the coordinates of its own PIVlab example as one repeated value
            raise InputError(
                f"{path}: pivpy read the vectors' {ax} coordinates as one value "
                f"({c[0]:g} for all {c.size}): the positions are lost, nothing can be placed "
                "in the drum (export the vectors as text, x y u v per line, and import that)"
            )
    pu, vu = header_units(files[0])
    ds.attrs["position_unit"], ds.attrs["velocity_unit"] = pu, vu
    ds.attrs["files"] = [str(f) for f in files]
    return ds


@dataclass(frozen=True)
class ImportOptions:
    """What the vector files do not say (see the module docstring); lengths in position units."""

    center: tuple[float, float]
    radius: float | None = None
    y_axis: str = "down"
    position_unit: str = "auto"
    velocity_unit: str = "auto"
    m_per_px: float | None = None
    dt_s: float | None = None
    theta_deg: float | None = None
    images: str | None = None
    use_flags: str | bool = "auto"

    @classmethod
    def from_dict(cls, d: dict) -> ImportOptions:
        d = dict(d or {})
        if "center" not in d:
            raise InputError("importing PIV vectors needs the drum centre in the files' "
                             "coordinates: center = [x, y] in the [piv_import] table")
        known = set(cls.__dataclass_fields__)
        bad = sorted(set(d) - known)
        if bad:
            raise InputError(f"unknown [piv_import] setting(s) {', '.join(bad)} "
                             f"(known: {', '.join(sorted(known))})")
        d["center"] = tuple(float(c) for c in d["center"])
        if d.get("theta_deg") is not None and not np.isfinite(d["theta_deg"]):
            d["theta_deg"] = None
        opt = cls(**d)
        if opt.y_axis not in ("down", "up"):
            raise InputError(f"y_axis must be 'down' or 'up', got {opt.y_axis!r}")
        return opt


def _resolve_units(ds, opts: ImportOptions) -> tuple[str, str]:
    pu = opts.position_unit
    vu = opts.velocity_unit
    if pu == "auto":
        pu = ds.attrs.get("position_unit") or str(ds["x"].attrs.get("units", "px"))
    if vu == "auto":
        vu = ds.attrs.get("velocity_unit") or str(ds["u"].attrs.get("units", "px/frame"))
    pu = {"pix": "px", "pixel": "px", "pixels": "px"}.get(pu.lower(), pu.lower())
    vu = {"pix": "px/frame", "pixel": "px/frame", "px": "px/frame", "pix/dt": "px/frame",
          "m": "m/s", "mm": "mm/s"}.get(vu.lower(), vu.lower())
    if pu not in ("px", *_POSITION_M):
        raise InputError(f"unknown position unit {pu!r} (px, mm, cm or m)")
    if vu not in ("px/frame", "px/s", *_VELOCITY_M_S):
        raise InputError(f"unknown velocity unit {vu!r} (px/frame, px/s, mm/s, cm/s or m/s)")
    return pu, vu


def to_si(ds, opts: ImportOptions, *, drum_radius_m: float | None = None):
    """Vector fields in the drum frame, SI: ``X, Y`` (m, Y up, origin at the centre), ``vX, vY``.

    Parameters
    ----------
    ds : xarray.Dataset
        From :func:`read_vector_fields`.
    opts : ImportOptions
    drum_radius_m : float, optional
        Inner drum radius, to get the scale of pixel positions when ``m_per_px`` is not given
        (with ``opts.radius`` in pixels).

    Returns
    -------
    X, Y : ndarray, shape (ny, nx)
    vX, vY : ndarray, shape (nt, ny, nx)
    valid : ndarray of bool, shape (nt, ny, nx)
    R_m : float
    info : dict
        ``position_unit, velocity_unit, m_per_unit``.
    """
    pu, vu = _resolve_units(ds, opts)
    if pu == "px":
        m_per_unit = opts.m_per_px
        if m_per_unit is None and drum_radius_m and opts.radius:
            m_per_unit = drum_radius_m / opts.radius
        if not m_per_unit:
            raise InputError("vector positions are in pixels: give m_per_px, or the drum radius "
                             "in px (radius) and its diameter in m (drum_diameter_m)")
    else:
        m_per_unit = _POSITION_M[pu]
    if vu == "px/frame":
        if not opts.dt_s:
            raise InputError("velocities are pixel displacements per pair: give dt_s (the time "
                             "between the two images; pair gap / fps)")
        if opts.m_per_px is None and pu != "px":
            raise InputError("velocities in pixels need m_per_px")
        v_scale = (opts.m_per_px or m_per_unit) / opts.dt_s
    elif vu == "px/s":
        v_scale = opts.m_per_px or (m_per_unit if pu == "px" else None)
        if v_scale is None:
            raise InputError("velocities in px/s need m_per_px")
    else:
        v_scale = _VELOCITY_M_S[vu]
    if opts.radius is not None:
        R_m = opts.radius * m_per_unit
    elif drum_radius_m:
        R_m = drum_radius_m
    else:
        raise InputError("give the drum radius (radius in the files' units, or drum_diameter_m)")
    ds = ds.transpose("t", "y", "x")
    x = np.asarray(ds["x"], dtype=float)
    y = np.asarray(ds["y"], dtype=float)
    xx, yy = np.meshgrid(x, y)
    sgn = 1.0 if opts.y_axis == "up" else -1.0
    X = (xx - opts.center[0]) * m_per_unit
    Y = sgn * (yy - opts.center[1]) * m_per_unit
    u = np.asarray(ds["u"], dtype=float)
    v = np.asarray(ds["v"], dtype=float)
    vX, vY = u * v_scale, sgn * v * v_scale
    valid = np.isfinite(vX) & np.isfinite(vY)
    use_flags = opts.use_flags
    if use_flags == "auto":
        # PIVlab's typevector (1 valid, 0 masked) and Insight's CHC (> 0 valid) are validity
        # flags; OpenPIV text files put a flag or the signal-to-noise in that column, and
        # pivpy cannot tell which: there only NaN vectors count as missing.
        files = ds.attrs.get("files") or [""]
        use_flags = Path(str(files[0])).suffix.lower() in (".vec", ".mat")
    if use_flags and "chc" in ds:
        chc = np.asarray(ds["chc"], dtype=float)
        valid &= ~(np.isfinite(chc) & (chc <= 0))
    if not use_flags:
        # pivpy's OpenPIV reader turns NaN (masked) vectors into u = v = 0; in a drum an exact
        # zero vector is a masked window, not grains at rest, so it is dropped, not averaged.
        valid &= ~((u == 0) & (v == 0))
    valid &= (np.hypot(X, Y) < R_m)[None]
    return X, Y, vX, vY, valid, R_m, {"position_unit": pu, "velocity_unit": vu,
                                        "m_per_unit": m_per_unit}


def _grid_step(X, Y) -> float:
    dx = np.diff(np.unique(np.round(X, 12)))
    dy = np.diff(np.unique(np.round(Y, 12)))
    steps = np.concatenate([dx[dx > 0], dy[dy > 0]])
    return float(np.median(steps)) if steps.size else 0.0


def _top_edge_line(X, Y, valid):
    """Fit the top edge of the valid vectors: per column the highest valid one; robust line."""
    xs, ys = [], []
    for j in range(X.shape[1]):
        col = valid[:, j]
        if col.any():
            i = np.argmax(np.where(col, Y[:, j], -np.inf))
            xs.append(X[i, j])
            ys.append(Y[i, j])
    if len(xs) < 4:
        raise InputError("too few valid vectors to find the free surface; give theta_deg")
    xs, ys = np.array(xs), np.array(ys)
    keep = np.ones(xs.size, bool)
    for _ in range(3):  # trim the columns cut by the wall, where the edge is the rim
        a, b = np.polyfit(xs[keep], ys[keep], 1)
        r = ys - (a * xs + b)
        s = 1.4826 * np.median(np.abs(r[keep] - np.median(r[keep]))) + 1e-12
        keep = np.abs(r) < 3 * s
    return float(a), float(b)


def _surface_of_field(X, Y, valid, theta_rad, rotation, R_m, step):
    """theta, rotation and H of one field from the edge of its valid vectors."""
    if theta_rad is None:
        a, _ = _top_edge_line(X, Y, valid)
        theta_rad = math.atan(abs(a))
        if rotation == "auto":
            rotation = "ccw" if a > 0 else "cw"  # rises to the right: ccw (geometry.py)
    _, z = surface_coordinates(X, Y, theta_rad, rotation, R_m)
    H = float(np.max(z[valid])) + 0.5 * step
    return theta_rad, rotation, min(H, 2 * R_m)


def slice_fields(X, Y, vX, vY, valid, *, R_m, theta_rad, rotation, slice_width_m):
    """Cut each field to Sigma in the surface frame: a list of
    :class:`drumpiv.piv.strip.SliceField`.

    Parameters
    ----------
    X, Y, vX, vY, valid
        From :func:`to_si`.
    R_m : float
    theta_rad : float or None
        Surface angle; None: fitted per field to the top edge of the valid vectors.
    rotation : {"cw", "ccw", "auto"}
        "auto" reads it from the surface tilt (needs the fitted line) or, with theta given,
        from the flow: the surface flows downhill, away from the side the drum lifts.
    slice_width_m : float

    Returns
    -------
    fields : list of SliceField
    surface : pandas.DataFrame
        ``frame, time_s, theta_deg, H_m, c_m, ok, rises_to_the_right`` per field.
    rotation : str
    """
    from drumpiv.piv.strip import SliceField

    step = _grid_step(X, Y)
    if rotation == "auto" and theta_rad is not None:
        # Near the surface the flow runs downhill: leftward (vX < 0) when it rises to the right.
        top = valid & (Y > np.nanpercentile(np.where(valid, Y[None], np.nan), 80))
        vxm = np.nanmean(np.where(top, vX, np.nan))
        rotation = "ccw" if vxm < 0 else "cw"
    fields, rows = [], []
    for t in range(vX.shape[0]):
        ok_t = valid[t]
        th, rot, H = _surface_of_field(X, Y, ok_t, theta_rad, rotation, R_m, step)
        if rotation == "auto":
            rotation = rot
        x_s, z = surface_coordinates(X, Y, th, rotation, R_m)
        vx, vz = velocity_to_surface(vX[t], vY[t], th, rotation)
        keep = (np.abs(x_s) <= 0.5 * slice_width_m) & (z >= 0) & (z <= H)
        sel = keep & ok_t
        n_total = int(keep.sum())
        fields.append(SliceField(
            x_s_m=x_s[keep], z_m=z[keep], vx_m_s=vx[keep], vz_m_s=vz[keep],
            valid=sel[keep], s2n=np.full(n_total, np.nan), n_rejected=int(n_total - sel.sum()),
            n_total=n_total,
        ))
        rows.append((t, float(t), math.degrees(th), H, R_m - H, True, rotation == "ccw"))
    surface = pd.DataFrame(rows, columns=["frame", "time_s", "theta_deg", "H_m", "c_m", "ok",
                                          "rises_to_the_right"])
    return fields, surface, rotation


def theta_from_images(images, drum: DrumFrame, *, grain_diameter_m: float | None = None,
                      fps: float | None = None, n_frames: int = 25) -> tuple[float, str, int]:
    """Mean free-surface angle and rotation sense detected on frames of the recording.

    Parameters
    ----------
    images : path-like
        An image folder or a video, in the same pixel frame as ``drum``.
    drum : DrumFrame
        The drum in those images (pixels, y down).
    grain_diameter_m : float, optional
        Passed to the surface detection.
    fps : float, optional
        Frame rate, for an image folder without one (any value: only the angles are used).
    n_frames : int
        Frames sampled evenly over the recording.

    Returns
    -------
    theta_deg : float
    rotation : {"cw", "ccw"}
    n_ok : int
        Frames where a surface was found.
    """
    from drumpiv.camera.drum_frame import rotation_from_rise
    from drumpiv.camera.video import open_frames
    from drumpiv.surface.detect import detect_surface

    src = open_frames(images, fps=fps or 1.0)
    try:
        n = len(src)
        idx = np.unique(np.linspace(0, n - 1, min(n, n_frames)).astype(int))
        lines = [detect_surface(src.read(int(src.frame_indices[i])), drum,
                                grain_diameter_m=grain_diameter_m) for i in idx]
    finally:
        src.close()
    ok = [ln for ln in lines if ln.ok]
    if not ok:
        raise InputError(f"{images}: no free surface found on {len(lines)} frame(s)")
    rises = sum(bool(ln.rises_to_the_right) for ln in ok)
    rotation = rotation_from_rise(rises > len(ok) / 2)
    return float(np.degrees(np.mean([ln.theta_rad for ln in ok]))), rotation, len(ok)


@dataclass
class ImportedRegime:
    """Regime of an imported run: assumed rolling (no surface time series in vector files)."""

    regime: str = "rolling"
    reason: str = "assumed: imported PIV vectors carry no time series of the surface"


def measure_vectors(path: str | os.PathLike, settings, options: dict | ImportOptions | None = None):
    """Import vector files as one run: the same Sigma, profile and result as a measured video.

    Parameters
    ----------
    path : path-like
        A vector file or a folder of them (one per frame pair).
    settings : drumpiv.pipeline.settings.AnalyzeSettings
        grain diameter, slice width, bin height, drum diameter, rotation.
    options : dict or ImportOptions
        See :class:`ImportOptions`.

    Returns
    -------
    drumpiv.pipeline.measure.VideoResult
    """
    import time

    from drumpiv.pipeline.locate import DrumLocation
    from drumpiv.pipeline.measure import VideoResult
    from drumpiv.piv.profile import ProfileAccumulator

    t0 = time.perf_counter()
    opts = options if isinstance(options, ImportOptions) else ImportOptions.from_dict(options)
    ds = read_vector_fields(path)
    R_drum = 0.5 * settings.drum_diameter_m if settings.drum_diameter_m else None
    X, Y, vX, vY, valid, R_m, info = to_si(ds, opts, drum_radius_m=R_drum)
    theta = math.radians(opts.theta_deg) if opts.theta_deg is not None else None
    d_m = settings.grain_diameter_m
    m_per_unit = info["m_per_unit"]
    drum = DrumFrame((opts.center[0], opts.center[1]), R_m / m_per_unit, m_per_unit)
    rotation = settings.rotation
    theta_source = "given" if theta is not None else "vector edge"
    if theta is None and opts.images:
        if info["position_unit"] != "px" or opts.y_axis != "down":
            raise InputError("images give the surface angle only when the vectors are in image "
                             "pixels (position_unit px, y_axis down)")
        th_deg, rot_img, n_ok = theta_from_images(opts.images, drum, grain_diameter_m=d_m,
                                                  fps=settings.fps)
        theta = math.radians(th_deg)
        rotation = rot_img if rotation == "auto" else rotation
        theta_source = f"images ({n_ok} frames)"
    fields, surface, rotation = slice_fields(
        X, Y, vX, vY, valid, R_m=R_m, theta_rad=theta, rotation=rotation,
        slice_width_m=settings.slice_width_d * d_m,
    )
    bin_m = settings.bin_d * d_m
    z_edges = np.arange(0.0, 2 * R_m + bin_m, bin_m)
    acc = ProfileAccumulator(z_edges, 0.5 * settings.slice_width_d * d_m)
    for f in fields:
        acc.add(f)
    rej = [f.rejected_fraction for f in fields]
    loc_kw = {"drum": drum, "source": f"import:{info}; theta from {theta_source}"}
    if "nominal_radius_m" in DrumLocation.__dataclass_fields__:
        loc_kw["nominal_radius_m"] = R_m
    return VideoResult(
        path=str(path), fps=1.0 / opts.dt_s if opts.dt_s else 1.0,
        shape=(X.shape[0], X.shape[1]), drum=DrumLocation(**loc_kw),
        rotation=rotation, rotation_source="forced" if settings.rotation != "auto" else "import",
        profile=acc.result(), surface=surface, regime=ImportedRegime(),
        n_pairs=len(fields), n_pairs_skipped=0,
        rejected_fraction_mean=float(np.mean(rej)) if rej else float("nan"),
        rejected_fraction_max=float(np.max(rej)) if rej else float("nan"),
        sample_field=fields[len(fields) // 2] if fields else None, sample_frame=None,
        sample_surface=None, seconds=time.perf_counter() - t0,
    )
