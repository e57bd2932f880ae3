"""Calibration of a camera set-up: drum rim, scale and frame rate, in a small TOML file.

One file per set-up (``calibration/NAME.toml``), written by ``drumpiv calibrate`` and read by
``drumpiv analyze --calibration``, which then skips the rim detection. The format is flat and
commented so that a person can read and edit it::

    format = "drumpiv-calibration-1"
    drum_diameter_m = 0.28        # inner diameter of the drum
    center_px = [640.0, 360.0]    # drum centre (x right, y down), pixels
    radius_px = 330.0             # inner rim radius, pixels
    m_per_px = 0.000424242        # = drum_diameter_m / (2 radius_px)
    fps = 60.0
    image_width_px = 1280
    image_height_px = 720
    rotation = "ccw"              # "cw", "ccw" or "auto" (read from each video's tilt)
    source = "run01.mp4"          # optional: the video it was made from

:func:`read_calibration` checks every key and their consistency and names the culprit.

The record only: finding a calibration on a video (rim, rotation sense from the surface tilt)
is a workflow above the surface detector, :func:`drumpiv.pipeline.calibrate.calibrate_video`.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.errors import InputError
from drumpiv.io import atomic_path

__all__ = [
    "Calibration",
    "read_calibration",
    "write_calibration",
    "validate_calibration",
    "FORMAT",
    "roll_from_level_line",
    "roll_from_plumb_line",
    "roll_through_ellipse",
    "lens_turn_of_line_deg",
    "lens_warning",
    "roll_from_line",
    "undistort_points",
    "LEVEL_UNKNOWN",
    "MAX_ELLIPSE",
]

#: Said once by calibrate, and a warning of analyze, when the camera roll is not known.
LEVEL_UNKNOWN = (
    "theta is measured against the image rows: the camera is assumed level; "
    "give --roll-deg or calibrate with --level-line"
)
#: Default bound on 1 - axis_ratio of the rim (a camera not square to the drum); above it
#: calibrate and analyze refuse unless --max-ellipse is raised.
MAX_ELLIPSE = 0.03
#: Above this 1 - axis_ratio the analysis warns (rim_ellipse) though it corrects it.
WARN_ELLIPSE = 0.01


def _segment(points, what: str):
    x1, y1, x2, y2 = (float(v) for v in points)
    if not all(math.isfinite(v) for v in (x1, y1, x2, y2)) or math.hypot(x2 - x1, y2 - y1) < 10:
        raise InputError(f"{what} needs two distinct points at least 10 px apart, got {points}")
    return x2 - x1, -(y2 - y1)  # screen vector, y up


def roll_from_level_line(points) -> float:
    """Camera roll (deg) from two image points ``(x1, y1, x2, y2)`` of a level edge.

    A level edge appears turned counter-clockwise on screen by the roll, so the roll is its
    inclination on screen (y up), folded into (-90, 90].
    """
    dx, dy = _segment(points, "--level-line")
    a = math.degrees(math.atan2(dy, dx))
    return (a + 90.0) % 180.0 - 90.0


def roll_from_plumb_line(points) -> float:
    """Camera roll (deg) from two image points ``(x1, y1, x2, y2)`` of a plumb line.

    The upward plumb direction appears turned counter-clockwise by the roll: ``(-sin r, cos r)``
    on screen (y up).
    """
    dx, dy = _segment(points, "--plumb-line")
    if dy < 0:
        dx, dy = -dx, -dy
    return math.degrees(math.atan2(-dx, dy))


def roll_through_ellipse(line_roll_deg: float, axis_ratio: float, ellipse_angle_deg: float,
                         line: str = "level") -> float:
    """The camera roll that shows a level (or plumb) line where it was seen, on a tilted camera.

    A :class:`~drumpiv.camera.drum_frame.DrumFrame` maps the drum frame to the screen by a
    turn by ``roll_deg`` and then the rim ellipse's squeeze (``axis_ratio`` along the minor
    axis, ``ellipse_angle_deg`` the major axis, CCW on screen). The squeeze turns every
    direction but its axes, so a level line seen at ``line_roll_deg``
    (:func:`roll_from_level_line`) is not turned by that roll: by up to ``(1 - q) / 2`` rad
    (random scene 016: a rim ratio 0.9888, a level line at +0.21 deg from an unrolled camera,
    and theta off by -0.22 deg when that angle was taken for the roll). Returned: the roll whose
    turn followed by the squeeze carries the true horizontal (``line="level"``) or the upward
    vertical (``line="plumb"``, ``line_roll_deg`` from :func:`roll_from_plumb_line`) onto the
    line's direction on screen. Equal to ``line_roll_deg`` on a circular rim.
    """
    if line not in ("level", "plumb"):
        raise ValueError(f"line must be level or plumb, got {line!r}")
    q = float(axis_ratio)
    if q == 1.0:
        return float(line_roll_deg)
    a, phi = math.radians(line_roll_deg), math.radians(ellipse_angle_deg)
    c, s = math.cos(phi), math.sin(phi)
    seen = (math.cos(a), math.sin(a)) if line == "level" else (-math.sin(a), math.cos(a))
    # undo the squeeze: in the ellipse's axes, the minor component is divided by q
    along, across = c * seen[0] + s * seen[1], (-s * seen[0] + c * seen[1]) / q
    vx, vy = c * along - s * across, s * along + c * across
    if line == "level":
        return math.degrees(math.atan2(vy, vx))
    return math.degrees(math.atan2(-vx, vy))


#: Radial distortion assumed for an uncorrected lens when judging where a level or plumb
#: line may be measured: ``rho -> rho (1 + k rho^2)``, ``rho`` over the half diagonal (the
#: convention of :func:`undistort_points`); 1 % is a plain webcam or zoom lens at its wide end.
LENS_BARREL_K = 0.01
#: A roll line whose possible turn by that lens exceeds this (deg) gets a warning
#: (``level_line_lens``) unless the lens coefficient is given.
WARN_LENS_TURN_DEG = 0.1
#: Largest |lens_k| accepted (a fisheye is outside the one-coefficient model).
MAX_LENS_K = 0.2


def _lens_centre_and_norm(image_size) -> tuple[float, float, float]:
    w, h = (float(v) for v in image_size)
    return (w - 1) / 2, (h - 1) / 2, math.hypot(w / 2, h / 2)


def undistort_points(points_xy, image_size, lens_k: float):
    """Where a distortion-free camera would show image points seen through a radial lens.

    The one-coefficient model about the image centre ``c = ((w - 1) / 2, (h - 1) / 2)``: the
    pixel at ``rho`` from ``c`` (``rho`` over the half diagonal ``hypot(w / 2, h / 2)``) shows
    what the ideal camera shows at ``rho (1 + lens_k rho^2)``; ``lens_k > 0`` is a barrel
    (the corners squeezed in), ``< 0`` a pincushion. It is the lab camera's ``barrel``
    (:mod:`drumpiv.synthetic.labcam`). OpenCV's ``k1`` maps the other way (ideal to seen) and
    over the focal length ``f``: to first order ``lens_k = -k1 (r_n / f)^2`` with
    ``r_n = hypot(w / 2, h / 2)``.

    Parameters
    ----------
    points_xy : array-like, (..., 2) or a flat sequence of x, y pairs
        Image points ``(x, y)`` in pixels (``y`` down).
    image_size : (int, int)
        ``(width, height)`` of the frames.
    lens_k : float
        The radial coefficient.

    Returns
    -------
    list of float
        The points, flat, in the order given.
    """
    xs = [float(v) for v in (points_xy.ravel() if hasattr(points_xy, "ravel") else points_xy)]
    if len(xs) % 2:
        raise ValueError("points_xy must hold x, y pairs")
    cx, cy, rn = _lens_centre_and_norm(image_size)
    out = []
    for x, y in zip(xs[0::2], xs[1::2], strict=True):
        dx, dy = x - cx, y - cy
        g = 1.0 + float(lens_k) * (dx * dx + dy * dy) / (rn * rn)
        out += [cx + dx * g, cy + dy * g]
    return out


def lens_turn_of_line_deg(points, image_size, k: float = LENS_BARREL_K,
                          line: str = "level") -> float:
    """How far (deg, signed) a radial lens ``k`` turns the roll read off a short line.

    A barrel (or pincushion) distortion about the image centre turns a horizontal segment at
    ``(x, y)`` from the centre (``y`` down) by ``+2 k x y / r_n^2`` rad in the sense of
    :func:`roll_from_level_line` and a vertical one by ``-2 k x y / r_n^2`` in that of
    :func:`roll_from_plumb_line` (``r_n``: the half diagonal; the convention of
    :func:`undistort_points`); zero on the image's middle row and column, largest in the
    corners. The roll read from the line is off by that much, and theta with it (bad_day: a
    level bar in the top-left corner of a 1280x720 frame, 1 % barrel: +0.36 deg; the drum
    itself, about the image centre, is hardly turned). ``image_size``: (w, h).
    """
    if line not in ("level", "plumb"):
        raise ValueError(f"line must be level or plumb, got {line!r}")
    x1, y1, x2, y2 = (float(v) for v in points)
    cx, cy, rn = _lens_centre_and_norm(image_size)
    x, y = (x1 + x2) / 2 - cx, (y1 + y2) / 2 - cy
    turn = math.degrees(2.0 * k * x * y / rn**2)
    return turn if line == "level" else -turn


def roll_from_line(points, line: str, image_size=None, lens_k: float | None = None) -> float:
    """The roll (deg) a level or plumb line gives, through the lens when its ``lens_k`` is known.

    The line's end points are taken back to where a distortion-free camera shows them
    (:func:`undistort_points`) before the angle is read, which removes the lens's turn of the
    line exactly in the one-coefficient model (random scene 004: a level bar in the top-left
    corner, 0.71 % barrel, read +0.26 deg off the camera's roll without it).
    """
    if line not in ("level", "plumb"):
        raise ValueError(f"line must be level or plumb, got {line!r}")
    pts = [float(v) for v in points]
    if lens_k:
        pts = undistort_points(pts, image_size, lens_k)
    return roll_from_level_line(pts) if line == "level" else roll_from_plumb_line(pts)


def lens_warning(cal) -> dict | None:
    """The ``level_line_lens`` warning of a calibration, or None.

    Raised when the roll was read from a level or plumb line, no lens coefficient was given,
    and the line lies where a plausible lens (:data:`LENS_BARREL_K`) would turn it by more
    than :data:`WARN_LENS_TURN_DEG` (a line on the image's middle row or column is safe).
    """
    if cal.roll_source not in ("level-line", "plumb-line") or cal.roll_line_px is None:
        return None
    if cal.lens_k is not None:
        return None
    line = "level" if cal.roll_source == "level-line" else "plumb"
    turn = lens_turn_of_line_deg(cal.roll_line_px, cal.image_size, k=LENS_BARREL_K, line=line)
    if abs(turn) <= WARN_LENS_TURN_DEG:
        return None
    per_percent = turn / (100 * LENS_BARREL_K)
    what = cal.roll_source.replace("-", " ")
    return {"code": "level_line_lens", "message": (
        f"the {what} lies off the image's middle row and column, where a lens turns "
        f"it: {per_percent:+.2f} deg of roll (and of theta) per 1 % of barrel; give the lens's "
        "coefficient (calibrate --lens-k) or draw the line near the middle row or column")}


FORMAT = "drumpiv-calibration-2"
# format 1 had no roll, ellipse or geometry source; it still reads (a level camera not known)
_FORMATS = ("drumpiv-calibration-1", FORMAT)
# 2 radius_px m_per_px must equal drum_diameter_m to this relative precision (values are
# written exactly; a hand edit of one without the other is caught)
_SCALE_RTOL = 1e-3


@dataclass(frozen=True)
class Calibration:
    """A camera set-up: where the drum is in the image, the scale and the frame rate.

    Attributes
    ----------
    center_px : (float, float)
        Drum centre ``(x, y)`` in image pixels (``y`` down).
    radius_px : float
        Inner rim radius, pixels.
    m_per_px : float
        Scale, metres per pixel.
    drum_diameter_m : float
        Inner diameter of the drum.
    fps : float
        Frames per second.
    image_size : (int, int)
        ``(width, height)`` of the frames, pixels.
    rotation : str
        ``"cw"``, ``"ccw"`` or ``"auto"``.
    source : str or None
        The video the calibration was made from.
    theta_deg : float or None
        Mean surface angle found while calibrating (information only).
    notes : dict
        Free-form extra keys (kept, not interpreted).
    roll_deg : float or None
        Camera roll, degrees (> 0: the true horizontal appears turned counter-clockwise on
        screen); None when unknown (theta is then measured against the image rows).
    roll_source : str or None
        How the roll was obtained: ``"given"``, ``"level-line"`` or ``"plumb-line"``.
    axis_ratio, ellipse_angle_deg : float
        The rim ellipse (minor/major; major axis CCW on screen from +x), 1.0/0.0 for a circle.
    geometry_source : str
        ``"detected"`` (rim detection) or ``"given"`` (``--center-px``/``--radius-px``).
    roll_line_px : (float, float, float, float) or None
        The level or plumb line the roll was read from, as given (screen pixels).
    lens_k : float or None
        The lens's radial coefficient given to calibrate (:func:`undistort_points`), with
        which the roll line was read; None: not given.
    rim_arc_deg, center_jackknife_px, radius_jackknife_px : float or None
        A detected rim's arc (degrees of the circumference its edge points cover) and the
        1-sigma of its centre and radius by a jackknife over arc sections
        (:class:`~drumpiv.camera.rim.RimFit`); None: not measured (geometry given, older files).
    """

    center_px: tuple[float, float]
    radius_px: float
    m_per_px: float
    drum_diameter_m: float
    fps: float
    image_size: tuple[int, int]
    rotation: str = "auto"
    source: str | None = None
    theta_deg: float | None = None
    notes: dict = field(default_factory=dict)
    roll_deg: float | None = None
    roll_source: str | None = None
    axis_ratio: float = 1.0
    ellipse_angle_deg: float = 0.0
    geometry_source: str = "detected"
    roll_line_px: tuple[float, float, float, float] | None = None
    lens_k: float | None = None
    rim_arc_deg: float | None = None
    center_jackknife_px: float | None = None
    radius_jackknife_px: float | None = None

    @property
    def rim_uncertainty(self) -> dict | None:
        """The detected rim's arc and jackknife 1-sigmas (:data:`RIM_UNCERTAINTY_KEYS`), or
        None where not measured (geometry given, a file older than them)."""
        if self.geometry_source != "detected" or self.center_jackknife_px is None:
            return None
        return {k: getattr(self, k) for k in RIM_UNCERTAINTY_KEYS}

    @property
    def roll_known(self) -> bool:
        """Whether the camera roll was measured or given (else theta assumes a level camera)."""
        return self.roll_deg is not None

    @property
    def drum(self) -> DrumFrame:
        """The full :class:`~drumpiv.camera.drum_frame.DrumFrame` (roll and rim ellipse in it)."""
        return DrumFrame(
            center_px=self.center_px,
            radius_px=self.radius_px,
            m_per_px=self.m_per_px,
            roll_deg=0.0 if self.roll_deg is None else float(self.roll_deg),
            axis_ratio=float(self.axis_ratio),
            ellipse_angle_deg=float(self.ellipse_angle_deg),
        )

    def drum_frame(self) -> DrumFrame:
        """Same as :attr:`drum` (a method, for symmetry with the pipeline's other steps)."""
        return self.drum

    @property
    def image_shape(self) -> tuple[int, int]:
        """``(height, width)`` of the frames, as numpy shapes read."""
        return (int(self.image_size[1]), int(self.image_size[0]))

    def check_frame_shape(self, shape: tuple[int, int], what: str = "the video") -> None:
        """Raise InputError unless frames of ``shape = (h, w)`` fit this calibration."""
        w, h = self.image_size
        if tuple(shape) != (h, w):
            raise InputError(
                f"calibration is for {w}x{h} frames but {what} has {shape[1]}x{shape[0]}: "
                "recalibrate (drumpiv calibrate) or pick the right file"
            )


_REQUIRED = (
    "drum_diameter_m",
    "center_px",
    "radius_px",
    "m_per_px",
    "fps",
    "image_width_px",
    "image_height_px",
)
#: A detected rim's uncertainty as the calibration keeps it: the arc its edge points cover and
#: the arc-section jackknife 1-sigmas of its centre and radius (:class:`RimFit
#: <drumpiv.camera.rim.RimFit>`).
RIM_UNCERTAINTY_KEYS = ("rim_arc_deg", "center_jackknife_px", "radius_jackknife_px")
# "piv": the set-up's PIV settings (drumpiv.piv.config reads and checks that table)
_KNOWN = set(_REQUIRED) | {
    "format",
    "rotation",
    "source",
    "theta_deg",
    "notes",
    "piv",
    "roll_deg",
    "roll_source",
    "axis_ratio",
    "ellipse_angle_deg",
    "geometry_source",
    "roll_line_px",
    "lens_k",
    *RIM_UNCERTAINTY_KEYS,
}
_ROLL_SOURCES = ("given", "level-line", "plumb-line")
_GEOMETRY_SOURCES = ("detected", "given")


def _positive(d: dict, key: str, where: str) -> float:
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
        raise InputError(f"{where}: key '{key}' must be a positive number, got {v!r}")
    return float(v)


def validate_calibration(data: dict, where: str = "calibration") -> Calibration:
    """Check a calibration mapping (as read from TOML) and build a :class:`Calibration`.

    Raises
    ------
    InputError
        A required key is missing, has the wrong type or sign, or the keys disagree
        (``2 radius_px m_per_px != drum_diameter_m``, centre outside the image, a rim that
        does not fit the image, an unknown rotation).
    """
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise InputError(f"{where}: missing key '{missing[0]}' (required: {', '.join(_REQUIRED)})")
    fmt = data.get("format", FORMAT)
    if fmt not in _FORMATS:
        raise InputError(f"{where}: key 'format' is {fmt!r}, expected {FORMAT!r}")
    D = _positive(data, "drum_diameter_m", where)
    r = _positive(data, "radius_px", where)
    mpp = _positive(data, "m_per_px", where)
    fps = _positive(data, "fps", where)
    size = []
    for key in ("image_width_px", "image_height_px"):
        v = data[key]
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise InputError(f"{where}: key '{key}' must be a positive integer, got {v!r}")
        size.append(v)
    c = data["center_px"]
    if (
        not isinstance(c, list)
        or len(c) != 2
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in c)
        or not all(math.isfinite(v) for v in c)
    ):
        raise InputError(f"{where}: key 'center_px' must be [x, y] in pixels, got {c!r}")
    cx, cy = float(c[0]), float(c[1])
    if not (0 <= cx < size[0] and 0 <= cy < size[1]):
        raise InputError(
            f"{where}: key 'center_px' = [{cx:g}, {cy:g}] lies outside the "
            f"{size[0]}x{size[1]} image"
        )
    if r > max(size):
        raise InputError(f"{where}: key 'radius_px' = {r:g} is larger than the image")
    if abs(2 * r * mpp - D) > _SCALE_RTOL * D:
        raise InputError(
            f"{where}: keys 'radius_px', 'm_per_px' and 'drum_diameter_m' disagree: "
            f"2 x {r:g} px x {mpp:g} m/px = {2 * r * mpp:.6g} m, not {D:g} m"
        )
    rotation = data.get("rotation", "auto")
    if rotation not in ("cw", "ccw", "auto"):
        raise InputError(f"{where}: key 'rotation' must be cw, ccw or auto, got {rotation!r}")
    source = data.get("source")
    if source is not None and not isinstance(source, str):
        raise InputError(f"{where}: key 'source' must be a string, got {source!r}")
    theta = data.get("theta_deg")
    if theta is not None and (isinstance(theta, bool) or not isinstance(theta, int | float)):
        raise InputError(f"{where}: key 'theta_deg' must be a number, got {theta!r}")
    roll = data.get("roll_deg")
    if roll is not None and (
        isinstance(roll, bool) or not isinstance(roll, int | float) or not abs(roll) <= 45.0
    ):
        raise InputError(
            f"{where}: key 'roll_deg' must be a number of degrees in [-45, 45], got {roll!r}"
        )
    roll_source = data.get("roll_source")
    if roll_source is not None and roll_source not in _ROLL_SOURCES:
        raise InputError(
            f"{where}: key 'roll_source' must be one of {', '.join(_ROLL_SOURCES)}, "
            f"got {roll_source!r}"
        )
    q = data.get("axis_ratio", 1.0)
    if isinstance(q, bool) or not isinstance(q, int | float) or not 0.5 < q <= 1.0:
        raise InputError(f"{where}: key 'axis_ratio' must be in (0.5, 1] (minor/major), got {q!r}")
    e_ang = data.get("ellipse_angle_deg", 0.0)
    if isinstance(e_ang, bool) or not isinstance(e_ang, int | float) or not math.isfinite(e_ang):
        raise InputError(f"{where}: key 'ellipse_angle_deg' must be a number, got {e_ang!r}")
    geo = data.get("geometry_source", "detected")
    if geo not in _GEOMETRY_SOURCES:
        raise InputError(f"{where}: key 'geometry_source' must be detected or given, got {geo!r}")
    line = data.get("roll_line_px")
    if line is not None and (
        not isinstance(line, list) or len(line) != 4
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in line)
        or not all(math.isfinite(v) for v in line)
    ):
        raise InputError(f"{where}: key 'roll_line_px' must be [x1, y1, x2, y2], got {line!r}")
    lens_k = data.get("lens_k")
    if lens_k is not None and (
        isinstance(lens_k, bool) or not isinstance(lens_k, int | float)
        or not abs(lens_k) <= MAX_LENS_K
    ):
        raise InputError(
            f"{where}: key 'lens_k' must be a number in [-{MAX_LENS_K}, {MAX_LENS_K}], "
            f"got {lens_k!r}")
    rim_numbers = {}
    for key in RIM_UNCERTAINTY_KEYS:
        v = data.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)
                              or not v >= 0):
            raise InputError(f"{where}: key '{key}' must be a number >= 0, got {v!r}")
        rim_numbers[key] = None if v is None else float(v)
    notes = dict(data.get("notes", {})) if isinstance(data.get("notes", {}), dict) else {}
    unknown = sorted(set(data) - _KNOWN)
    if unknown:
        raise InputError(
            f"{where}: unknown key '{unknown[0]}' (a typo?); "
            f"known keys: {', '.join(sorted(_KNOWN))}"
        )
    return Calibration(
        center_px=(cx, cy),
        radius_px=r,
        m_per_px=mpp,
        drum_diameter_m=D,
        fps=fps,
        image_size=(size[0], size[1]),
        rotation=rotation,
        source=source,
        theta_deg=None if theta is None else float(theta),
        notes=notes,
        roll_deg=None if roll is None else float(roll),
        roll_source=roll_source if roll is not None else None,
        axis_ratio=float(q),
        ellipse_angle_deg=float(e_ang),
        geometry_source=geo,
        roll_line_px=None if line is None else tuple(float(v) for v in line),
        lens_k=None if lens_k is None else float(lens_k),
        **rim_numbers,
    )


def read_calibration(path: str | os.PathLike) -> Calibration:
    """Read and check a calibration TOML file.

    Raises
    ------
    InputError
        Missing or unreadable file, invalid TOML, or any problem found by
        :func:`validate_calibration` (the message names the key).
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such calibration file")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: not a valid TOML file ({exc})") from None
    return validate_calibration(data, where=str(p))


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(float(v))  # shortest repr that reads back exactly
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def calibration_toml(cal: Calibration, header: str | None = None) -> str:
    """The TOML text of a calibration (flat, commented)."""
    lines = []
    if header:
        lines += [f"# {h}".rstrip() for h in header.splitlines()]
        lines.append("")
    rows = [
        ("format", FORMAT, "drumpiv calibration file"),
        ("drum_diameter_m", cal.drum_diameter_m, "inner diameter of the drum, m"),
        ("center_px", [float(cal.center_px[0]), float(cal.center_px[1])], "drum centre (x, y)"),
        ("radius_px", float(cal.radius_px), "inner rim radius, px"),
        ("m_per_px", float(cal.m_per_px), "scale = drum_diameter_m / (2 radius_px)"),
        ("fps", float(cal.fps), "frames per second"),
        ("image_width_px", int(cal.image_size[0]), ""),
        ("image_height_px", int(cal.image_size[1]), ""),
        ("rotation", cal.rotation, "cw | ccw (as the camera sees it) | auto"),
        ("geometry_source", cal.geometry_source, "detected | given (--center-px/--radius-px)"),
        ("axis_ratio", float(cal.axis_ratio), "rim ellipse minor/major (1 = circle)"),
        ("ellipse_angle_deg", float(cal.ellipse_angle_deg), "major axis, CCW on screen from +x"),
    ]
    if cal.center_jackknife_px is not None and cal.radius_jackknife_px is not None:
        if cal.rim_arc_deg is not None:
            rows.append(("rim_arc_deg", float(cal.rim_arc_deg), "arc the rim's edge was seen on"))
        rows.append(("center_jackknife_px", float(cal.center_jackknife_px),
                     "1-sigma of the centre, jackknife over arc sections"))
        rows.append(("radius_jackknife_px", float(cal.radius_jackknife_px),
                     "1-sigma of the radius, the same"))
    if cal.roll_deg is not None:
        rows.append(("roll_deg", float(cal.roll_deg), "camera roll, > 0: horizon turned CCW"))
        rows.append(("roll_source", cal.roll_source or "given", "given | level-line | plumb-line"))
        if cal.roll_line_px is not None:
            rows.append(("roll_line_px", [float(v) for v in cal.roll_line_px],
                         "the line the roll was read from, x1 y1 x2 y2"))
    if cal.lens_k is not None:
        rows.append(("lens_k", float(cal.lens_k), "lens radial coefficient (> 0: barrel)"))
    if cal.theta_deg is not None:
        rows.append(("theta_deg", float(cal.theta_deg), "mean surface angle seen (info only)"))
    if cal.source is not None:
        rows.append(("source", str(cal.source), "video the calibration was made from"))
    for key, value, comment in rows:
        text = f"{key} = {_toml_value(value)}"
        lines.append(f"{text:<40} # {comment}" if comment else text)
    if cal.notes:
        lines += ["", "[notes]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in cal.notes.items()]
    return "\n".join(lines) + "\n"


def write_calibration(path: str | os.PathLike, cal: Calibration, header: str | None = None) -> Path:
    """Write a calibration TOML atomically (checked by reading it back). Returns the path."""

    text = calibration_toml(cal, header)
    validate_calibration(tomllib.loads(text), where=str(path))
    p = Path(path)
    with atomic_path(p) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return p


def given_rim(center_px, radius_px, shape):
    """A RimFit for a rim given by hand (checked against the image ``shape = (h, w)``)."""
    from drumpiv.camera.rim import RimFit

    cx, cy = (float(v) for v in center_px)
    r = float(radius_px)
    h, w = shape
    if not (math.isfinite(cx) and math.isfinite(cy) and 0 <= cx < w and 0 <= cy < h):
        raise InputError(f"--center-px {cx:g},{cy:g} lies outside the {w}x{h} image")
    if not (math.isfinite(r) and 0 < r <= max(h, w)):
        raise InputError(f"--radius-px must be > 0 and fit the {w}x{h} image, got {r:g}")
    return RimFit((cx, cy), r, 0.0, 1.0, 0, r)


def check_ellipse(axis_ratio: float, max_ellipse: float, where: str) -> None:
    """Refuse a rim further from a circle than ``max_ellipse`` (1 - minor/major)."""
    if 1.0 - axis_ratio > max_ellipse:
        raise InputError(
            f"{where}: the rim is an ellipse (axis ratio {axis_ratio:.4f}, "
            f"{1 - axis_ratio:.1%} from round, more than {max_ellipse:.0%}): the camera looks "
            "at the drum obliquely; square it up, or accept it with --max-ellipse "
            f"{min(0.2, round(1 - axis_ratio + 0.01, 2)):g}"
        )
