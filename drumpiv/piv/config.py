"""The ``[piv]`` table: PIV settings with OpenPIV's names, checked up front, printed resolved.

A ``[piv]`` table (``analyze --piv-config FILE.toml``, the ``[piv]`` table of a calibration TOML
or of a batch config) may use OpenPIV's ``windef`` names where drumpiv has the same setting
(``windowsizes``, ``overlap``, ``num_iterations``, ``subpixel_method``, ``sig2noise_threshold``,
``median_threshold``, ``filter_method`` ...) or drumpiv's own :class:`drumpiv.piv.strip.PIVSettings`
field names. :func:`normalize_piv_table` checks every key and value and raises one
:class:`~drumpiv.errors.InputError` listing every problem (a ``did you mean`` for a misspelt
key); :func:`piv_settings_from_table` builds the settings; :func:`resolved_piv_toml` writes the
TOML of the settings resolved for a grain size (``analyze --print-piv-config``).

OpenPIV's settings that drumpiv does not have are refused with the reason and what to use
instead (never silently ignored): a setting that seems to be honoured but is not would make the
user trust the wrong numbers.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import tomllib
from pathlib import Path

from drumpiv.errors import InputError

__all__ = [
    "OPENPIV_NAMES",
    "normalize_piv_table",
    "piv_settings_from_table",
    "read_piv_config",
    "merge_piv_tables",
    "resolved_piv_toml",
]

#: OpenPIV ``windef`` setting -> drumpiv ``PIVSettings`` field (same meaning).
OPENPIV_NAMES = {
    "windowsizes": "window_sizes",
    "overlap": "overlaps",
    "subpixel_method": "subpixel_method",
    "normalized_correlation": "normalized_correlation",
    "backend": "backend",
    "deformation_method": "deformation_method",
    "sig2noise_threshold": "sig2noise_threshold",
    "sig2noise_mask": "sig2noise_width",
    "median_threshold": "median_threshold",
    "median_size": "median_size",
    "filter_method": "replace_method",
    "max_filter_iteration": "replace_max_iter",
    "filter_kernel_size": "replace_kernel_size",
}
# OpenPIV names handled by a conversion (see _convert_openpiv)
_CONVERTED = (
    "num_iterations",
    "interpolation_order",
    "search_area_size",
    "min_max_u_disp",
    "min_max_v_disp",
)
# OpenPIV settings whose only value drumpiv supports is the one it always uses
_FIXED = {
    "validation_first_pass": (True, "drumpiv validates every pass"),
    "median_normalized": (True, "drumpiv's median test is always the normalised one"),
    "replace_vectors": (True, "drumpiv always replaces outliers for the next pass's predictor"),
    "sig2noise_validate": (True, "drumpiv always applies the peak-ratio test"),
    "sig2noise_method": ("peak2peak", "drumpiv's signal-to-noise is the peak-to-second-peak ratio"),
    "smoothn": (False, "drumpiv does not smooth the field (it would blur v_x(z))"),
}
# OpenPIV settings drumpiv does not have, and what to use instead
_NOT_HERE = {
    "std_threshold": "no global std test: a drum's field spans the fast surface layer and the "
    "slow bed, so a global std test rejects the surface; use median_threshold",
    "correlation_method": "drumpiv picks the correlation per pass (circular FFT for the "
    "predictor, normalised linear for the later passes): see 'correlation' and "
    "'first_pass_correlation'",
    "static_mask": "give a mask image with --mask PNG (non-zero = excluded)",
    "roi": "give a mask image with --mask PNG; the bed is found in every frame",
    "dynamic_masking_method": "the bed mask comes from the drum rim and the free surface",
    "dynamic_masking_threshold": "the bed mask comes from the drum rim and the free surface",
    "dynamic_masking_filter_size": "the bed mask comes from the drum rim and the free surface",
    "scaling_factor": "the scale comes from the calibration or the drum diameter",
    "dt": "the time between frames comes from the video's frame rate (--fps)",
    "smoothn_p": "drumpiv does not smooth the field",
    "use_vectorized": "drumpiv's code is vectorised throughout",
    "n_cpus": "use analyze --jobs",
    "invert": "drumpiv finds bright or dark beds itself",
}
for _k in (
    "filepath_images",
    "save_path",
    "save_folder_suffix",
    "frame_pattern_a",
    "frame_pattern_b",
    "save_plot",
    "show_plot",
    "scale_plot",
    "show_all_plots",
    "fmt",
):
    _NOT_HERE[_k] = "a file or plot setting of OpenPIV's scripts; analyze --out sets the outputs"

_CHOICES = {
    "subpixel_method": ("gaussian", "parabolic", "centroid"),
    "correlation": ("auto", "masked", "fft"),
    "first_pass_correlation": ("same", "fft"),
    "backend": ("auto", "rust", "scipy"),
    "deformation_method": ("symmetric", "second image"),
    "interpolation": ("linear", "cubic"),
    "replace_method": ("localmean", "disk", "distance"),
}
# (low, high, low inclusive) per numeric field; None = unbounded
_RANGES = {
    "passes": (2, 3, True),
    "sig2noise_threshold": (0.0, None, False),
    "sig2noise_width": (1, None, True),
    "median_threshold": (0.0, None, False),
    "median_epsilon_px": (0.0, None, True),
    "median_size": (1, None, True),
    "max_displacement_px": (0.0, None, False),
    "max_speed_m_s": (0.0, None, False),
    "mask_threshold": (0.0, 1.0, False),
    "min_overlap_ratio": (0.0, 1.0, False),
    "search_radius_px": (1, None, True),
    "replace_max_iter": (1, None, True),
    "replace_kernel_size": (1, None, True),
    "surface_margin_px": (0.0, None, True),
    "wall_margin_px": (0.0, None, True),
    "strip_margin_px": (0, None, True),
    "strip_grain_px": (8.0, None, True),
    "high_pass_d": (0.0, None, False),
    "intensity_cap_std": (0.0, None, False),
}


def _fields() -> dict:
    from drumpiv.piv.strip import PIVSettings

    return {f.name: f for f in dataclasses.fields(PIVSettings)}


def _kind(field) -> str:
    t = str(field.type)
    if "tuple" in t:
        return "windows"
    for k in ("bool", "int", "float", "str"):
        if t.startswith(k):
            return k
    return "any"


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _windows(key: str, value, problems: list) -> tuple | None:
    """OpenPIV's ``windowsizes``/``overlap`` (ints: square) or drumpiv's ``[rows, cols]`` pairs."""
    if not isinstance(value, list | tuple) or not value:
        problems.append(f"'{key}' must be a list with one entry per pass, got {value!r}")
        return None
    out = []
    for w in value:
        if isinstance(w, int) and not isinstance(w, bool):
            out.append((w, w))
        elif (
            isinstance(w, list | tuple)
            and len(w) == 2
            and all(isinstance(x, int) and not isinstance(x, bool) for x in w)
        ):
            out.append((int(w[0]), int(w[1])))
        else:
            problems.append(
                f"'{key}' entries must be integers (square windows) or [rows, columns] pairs of "
                f"integers, got {w!r}"
            )
            return None
    return tuple(out)


def _check_value(name: str, key: str, value, field, problems: list):
    kind = _kind(field)
    if kind == "bool":
        if not isinstance(value, bool):
            problems.append(f"'{key}' must be true or false, got {value!r}")
            return None
        return value
    if kind == "str":
        choices = _CHOICES.get(name)
        if not isinstance(value, str) or (choices and value not in choices):
            allowed = ", ".join(repr(c) for c in choices) if choices else "a string"
            problems.append(f"'{key}' must be one of {allowed}, got {value!r}")
            return None
        return value
    if kind == "windows":
        return _windows(key, value, problems)
    # numbers (int, float, float | None)
    if not _is_number(value):
        problems.append(f"'{key}' must be a number, got {value!r}")
        return None
    if kind == "int" and not float(value).is_integer():
        problems.append(f"'{key}' must be an integer, got {value!r}")
        return None
    lo, hi, lo_incl = _RANGES.get(name, (None, None, True))
    if (lo is not None and (value < lo or (value == lo and not lo_incl))) or (
        hi is not None and value > hi
    ):
        rng = (
            f"{'>=' if lo_incl else '>'} {lo}"
            if hi is None
            else f"in {'[' if lo_incl else '('}{lo}, {hi}]"
        )
        problems.append(f"'{key}' must be {rng}, got {value!r}")
        return None
    return int(value) if kind == "int" else float(value)


def _suggest(key: str, known) -> str:
    close = difflib.get_close_matches(key, list(known), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _convert_openpiv(key: str, value, out: dict, problems: list) -> None:
    if key == "num_iterations":
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
            problems.append(f"'num_iterations' must be a positive integer, got {value!r}")
            return
        out["_num_iterations"] = value
    elif key == "interpolation_order":
        orders = {1: "linear", 3: "cubic"}
        if value not in orders or isinstance(value, bool):
            problems.append(
                f"'interpolation_order' must be 1 (bilinear) or 3 (bicubic), got {value!r}"
            )
            return
        out["interpolation"] = orders[value]
    elif key == "search_area_size":
        vals = value if isinstance(value, list | tuple) else [value]
        if not vals or not all(isinstance(v, int) and not isinstance(v, bool) for v in vals):
            problems.append(f"'search_area_size' must be an integer or a list, got {value!r}")
            return
        # checked against the windows once they are known (normalize_piv_table)
        out["_search_area_size"] = [int(v) for v in vals]
    else:  # min_max_u_disp, min_max_v_disp
        if (
            not isinstance(value, list | tuple)
            or len(value) != 2
            or not all(_is_number(v) for v in value)
            or not value[0] < value[1]
        ):
            problems.append(f"'{key}' must be [min, max] in pixels with min < max, got {value!r}")
            return
        # drumpiv's bound is one symmetric |u|, |v| <= bound on both components
        bound = max(abs(float(value[0])), abs(float(value[1])))
        out["max_displacement_px"] = max(out.get("max_displacement_px", 0.0), bound)


def normalize_piv_table(table: dict | None, where: str = "PIV settings") -> dict:
    """Check a ``[piv]`` table and return it as :class:`~drumpiv.piv.strip.PIVSettings` keyword
    arguments.

    Parameters
    ----------
    table : dict or None
        Keys are OpenPIV ``windef`` names (:data:`OPENPIV_NAMES`, ``num_iterations``,
        ``interpolation_order``, ``search_area_size``, ``min_max_u_disp``,
        ``min_max_v_disp``) or ``PIVSettings`` field names. Window sizes may be integers
        (square windows, OpenPIV's convention) or ``[rows, columns]`` pairs.
    where : str
        Named in the messages (the file and table).

    Returns
    -------
    dict
        ``PIVSettings`` field -> value, every value checked.

    Raises
    ------
    InputError
        One message listing every bad key (with a ``did you mean``) and every bad value.
    """
    if not table:
        return {}
    if not isinstance(table, dict):
        raise InputError(f"{where}: the PIV settings must be a table of key = value")
    fields = _fields()
    known = set(fields) | set(OPENPIV_NAMES) | set(_CONVERTED) | set(_FIXED)
    problems: list[str] = []
    out: dict = {}
    seen: dict = {}
    for key, value in table.items():
        if key in _NOT_HERE:
            problems.append(f"'{key}' (OpenPIV) has no drumpiv equivalent: {_NOT_HERE[key]}")
            continue
        if key in _FIXED:
            want, why = _FIXED[key]
            if value != want:
                problems.append(f"'{key}' can only be {want!r} here: {why}")
            continue
        if key in _CONVERTED:
            _convert_openpiv(key, value, out, problems)
            continue
        name = OPENPIV_NAMES.get(key, key)
        if name not in fields:
            problems.append(f"unknown PIV setting '{key}'{_suggest(key, known)}")
            continue
        if name in seen:
            problems.append(f"'{key}' and '{seen[name]}' set the same thing; give one")
            continue
        seen[name] = key
        checked = _check_value(name, key, value, fields[name], problems)
        if checked is not None:
            out[name] = checked
    n_iter = out.pop("_num_iterations", None)
    search = out.pop("_search_area_size", None)
    ws, ov = out.get("window_sizes"), out.get("overlaps")
    if n_iter is not None:
        if ws is not None:
            if n_iter > len(ws):
                problems.append(
                    f"'num_iterations' = {n_iter} but only {len(ws)} window size(s) are given"
                )
            else:  # OpenPIV runs the first num_iterations entries
                out["window_sizes"] = ws = ws[:n_iter]
                if ov is not None:
                    out["overlaps"] = ov = ov[:n_iter]
        elif n_iter in (2, 3):
            out["passes"] = n_iter
        else:
            problems.append(
                f"'num_iterations' = {n_iter} needs 'windowsizes' (without them drumpiv sizes "
                "the windows from the grain size, for 2 or 3 passes)"
            )
    if (ws is None) != (ov is None):
        problems.append("give both 'windowsizes' and 'overlap' (one entry per pass), or neither")
    elif ws is not None:
        if len(ws) != len(ov):
            problems.append(
                f"'windowsizes' has {len(ws)} entries and 'overlap' {len(ov)}: one per pass"
            )
        else:
            for i, (w, o) in enumerate(zip(ws, ov, strict=True)):
                if min(w) < 4 or o[0] >= w[0] or o[1] >= w[1] or min(o) < 0:
                    problems.append(
                        f"pass {i + 1}: window {list(w)} with overlap {list(o)}: need "
                        "0 <= overlap < window and windows of at least 4 px"
                    )
    if search is not None:
        first = max(ws[0]) if ws else None
        if first is None or search[0] > first:
            problems.append(
                "'search_area_size' larger than the first window is not supported: drumpiv's "
                "first pass searches within its window (up to half its size); give larger "
                "'windowsizes' or 'max_displacement_px'"
            )
    if problems:
        raise InputError(f"{where}: " + "; ".join(problems))
    return out


def piv_settings_from_table(table: dict | None, where: str = "PIV settings"):
    """:class:`~drumpiv.piv.strip.PIVSettings` from a ``[piv]`` table (see
    :func:`normalize_piv_table`).

    Any remaining inconsistency ``PIVSettings`` itself finds is an :class:`InputError` too.
    """
    from drumpiv.piv.strip import PIVSettings

    kw = normalize_piv_table(table, where)
    try:
        return PIVSettings(**kw)
    except (ValueError, TypeError) as exc:
        raise InputError(f"{where}: {exc}") from None


def read_piv_config(path: str | os.PathLike) -> dict:
    """The PIV table of a TOML file: its ``[piv]`` table, or the whole file if it has none.

    Checked at once (:func:`normalize_piv_table`); returns the table as written (OpenPIV names
    kept, so ``run.json`` records what the user gave).
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such PIV config file")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: not a valid TOML file ({exc})") from None
    table = data["piv"] if "piv" in data else data
    if "piv" in data and len(data) > 1:
        extra = ", ".join(sorted(k for k in data if k != "piv"))
        raise InputError(f"{p}: a PIV config holds a [piv] table only; also found: {extra}")
    normalize_piv_table(table, where=f"{p}, piv table")
    return dict(table)


def merge_piv_tables(*tables: dict | None) -> dict:
    """Later tables override earlier ones, key by key, after mapping OpenPIV names to drumpiv's
    (so ``windowsizes`` in a ``--piv-config`` overrides ``window_sizes`` of a calibration)."""
    out: dict = {}
    for t in tables:
        if t:
            out.update(normalize_piv_table(t))
    return out


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return repr(v)


# drumpiv field -> the name printed (OpenPIV's where it has one)
_PRINT_NAME = {v: k for k, v in OPENPIV_NAMES.items()}


def resolved_piv_toml(settings=None, grain_px: float | None = None, header: str = "") -> str:
    """The TOML text of PIV settings, window sizes resolved for grains of ``grain_px`` pixels.

    OpenPIV's names where drumpiv has the same setting, drumpiv's otherwise. Window sizes are
    ``[rows, columns]``: in Sigma's strip, rows run across ``z`` and columns along the surface.
    Settings with no value (``None``) are written as comments. The text reads back to the same
    settings (:func:`piv_settings_from_table`).
    """
    from drumpiv.piv.strip import PIVSettings

    s = settings if settings is not None else PIVSettings()
    if grain_px is not None:
        s = s.resolved(grain_px)
    lines = [f"# {h}".rstrip() for h in header.splitlines()] if header else []
    lines.append("[piv]")
    for f in dataclasses.fields(s):
        v = getattr(s, f.name)
        name = _PRINT_NAME.get(f.name, f.name)
        if f.name == "passes" and s.window_sizes is not None:
            continue  # the number of passes is the number of windows
        if v is None:
            note = "follow the grain size" if f.name in ("window_sizes", "overlaps") else "unset"
            lines.append(f"# {name} =  ({note})")
            continue
        if f.name in ("window_sizes", "overlaps"):
            v = [list(x) for x in v]
        text = f"{name} = {_toml(v)}"
        if f.name == "window_sizes":
            text += "  # per pass, [rows, columns] (an integer = square)"
        lines.append(text)
    return "\n".join(lines) + "\n"


def calibration_piv_table(path: str | os.PathLike | None) -> dict:
    """The checked ``[piv]`` table of a calibration TOML (drumpiv names), ``{}`` if it has none.

    A set-up with unusual grains can keep its PIV settings beside its rim and scale; the
    calibration itself is checked by :func:`drumpiv.camera.calibration.read_calibration`.
    """
    if not path:
        return {}
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        return {}  # read_calibration reports the file itself
    return normalize_piv_table(data.get("piv"), where=f"{p}, piv table")


def grain_px_for(
    grain_diameter_m: float | None,
    *,
    calibration: str | os.PathLike | None = None,
    drum_diameter_m: float | None = None,
    video: str | os.PathLike | None = None,
) -> float | None:
    """Grain diameter in pixels, for the window sizes, from what the user gave.

    The scale comes from the calibration file, or from the drum diameter and the rim found on
    ``video`` (the mean of a few frames, as ``analyze`` does). None when neither gives a scale
    (the windows then print as following the grain size).
    """
    if grain_diameter_m is None:
        return None
    if not (_is_number(grain_diameter_m) and grain_diameter_m > 0):
        raise InputError(f"--grain-diameter must be > 0 m, got {grain_diameter_m}")
    if calibration:
        from drumpiv.camera.calibration import read_calibration

        return grain_diameter_m / read_calibration(calibration).m_per_px
    if drum_diameter_m and video:
        from drumpiv.camera.rim import detect_drum
        from drumpiv.camera.video import mean_image, open_frames

        drum = detect_drum(mean_image(open_frames(video)), drum_diameter_m=drum_diameter_m)
        return grain_diameter_m / drum.m_per_px
    return None
