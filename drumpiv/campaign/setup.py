"""The set-up file ``drumpiv.toml``: what a lab writes once per drum, found as ruff finds its own.

Takes the videos of a run (or a folder) and the options typed; gives the set-up file that
applies (:func:`find_setup`), its values checked (:func:`read_setup`), the options merged with
their origins (:func:`merge_options`: the command line, then the file, then the defaults) and
the :class:`~drumpiv.pipeline.settings.AnalyzeSettings` of an ``analyze`` run
(:func:`analyze_settings`). :func:`write_setup` is ``drumpiv init``. The format is
``docs/setup.md``; an example is ``calibration/drumpiv.example.toml``.

Every function takes and gives plain values in the command line's names and units (metres,
rpm), so the command line and a Python API resolve a run the same way.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from pathlib import Path

from drumpiv.errors import InputError

__all__ = [
    "SETUP_NAME",
    "analyze_settings",
    "calibrate_options",
    "find_setup",
    "merge_options",
    "read_setup",
    "settings_fields",
    "write_setup",
]

#: The set-up file's name.
SETUP_NAME = "drumpiv.toml"

#: The tables and keys of a set-up file -> the option each sets (the command line's names)
#: and its kind: "length" (m, > 0), "positive", "number", "path" (relative to the file),
#: "rotation".
SCHEMA = {
    "drum": {"inner_diameter_m": ("drum_diameter", "length"),
             "omega_rpm": ("omega_rpm", "nonnegative"),
             "rotation": ("rotation", "rotation")},
    "grains": {"diameter_m": ("grain_diameter", "length")},
    "model": {"k": ("k", "positive"), "xi": ("xi", "positive")},
    "camera": {"calibration": ("calibration", "path"), "mask": ("mask", "path"),
               "roll_deg": ("roll_deg", "number")},
    "analysis": {"slice_width_d": ("slice_width_d", "positive"),
                 "bin_d": ("bin_d", "positive"),
                 "mode": ("mode", "text")},
}
#: Top-level keys besides the tables.
TOP_KEYS = {"format"}
FORMAT = "drumpiv-setup-1"


def find_setup(videos=(), *, cwd: str | os.PathLike | None = None) -> Path | None:
    """The set-up file that applies to ``videos``: ``drumpiv.toml`` in the first video's folder
    or the nearest parent that has one, else in ``cwd`` (the current folder); None if none.

    A video may be a file or an image folder (then the search starts in that folder).
    """
    starts = []
    if videos:
        first = Path(videos[0]).resolve()
        starts.append(first if first.is_dir() else first.parent)
    for start in starts:
        for folder in (start, *start.parents):
            cand = folder / SETUP_NAME
            if cand.is_file():
                return cand
    cand = Path(cwd or os.getcwd()) / SETUP_NAME
    return cand if cand.is_file() else None


def _check(value, kind: str, where: str, base: Path):
    if kind == "path":
        if not isinstance(value, str) or not value:
            raise InputError(f"{where} must be a path (a string), got {value!r}")
        p = Path(value).expanduser()
        return p if p.is_absolute() else (base / p)
    if kind == "rotation":
        if value not in ("auto", "cw", "ccw"):
            raise InputError(f"{where} must be auto, cw or ccw, got {value!r}")
        return value
    if kind == "text":
        if not isinstance(value, str):
            raise InputError(f"{where} must be a string, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InputError(f"{where} must be a number, got {value!r}")
    if kind in ("length", "positive") and not value > 0:
        raise InputError(f"{where} must be > 0, got {value!r}")
    if kind == "nonnegative" and not value >= 0:
        raise InputError(f"{where} must be >= 0, got {value!r}")
    return float(value)


def read_setup(path: str | os.PathLike, *, check_files: bool = True) -> dict:
    """The options a set-up file gives, checked: ``{option: value}`` in the command line's
    names and units (``drum_diameter``, ``grain_diameter`` in m, ``omega_rpm``, ``k``, ``xi``,
    ``calibration`` and ``mask`` as paths resolved against the file's folder, ``piv`` as the
    ``[piv]`` table ...).

    Raises InputError naming the file and the key for an unreadable file, an unknown table or
    key (a typo must not pass silently), a value of the wrong kind, or (``check_files``) a
    missing file named by ``calibration`` or ``mask``.
    """
    from drumpiv.piv.config import normalize_piv_table

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such set-up file")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: not a valid TOML file ({exc})") from None
    base = p.resolve().parent
    out: dict = {}
    for table, body in data.items():
        if table in TOP_KEYS:
            if table == "format" and body != FORMAT:
                raise InputError(f"{p}: format = {body!r}; this drumpiv reads {FORMAT!r}")
            continue
        if table == "piv":
            if not isinstance(body, dict):
                raise InputError(f"{p}: piv must be a table ([piv])")
            normalize_piv_table(body, where=f"{p}, [piv]")
            out["piv"] = dict(body)
            continue
        keys = SCHEMA.get(table)
        if keys is None or not isinstance(body, dict):
            known = ", ".join(f"[{t}]" for t in (*SCHEMA, "piv"))
            raise InputError(f"{p}: unknown table or key {table!r} (known tables: {known})")
        for key, value in body.items():
            if key not in keys:
                raise InputError(
                    f"{p}: unknown key {key!r} in [{table}] (known: {', '.join(keys)})"
                )
            option, kind = keys[key]
            out[option] = _check(value, kind, f"{p}: [{table}] {key}", base)
    for option in ("calibration", "mask") if check_files else ():
        if option in out and not out[option].is_file():
            raise InputError(f"{p}: {option} {out[option]}: no such file")
    return out


def merge_options(given: dict, setup: dict | None, defaults: dict, *,
                  setup_path: str | os.PathLike | None = None) -> tuple[dict, dict]:
    """The options of a run and where each came from.

    ``given``: the command line's options (None = not typed); ``setup``: :func:`read_setup`'s;
    ``defaults``: the values when neither gives one. Returns ``(values, sources)``, sources
    ``"command line"``, the set-up file's path, or ``"default"``. The ``[piv]`` tables merge key
    by key (the command line's ``--piv-config`` over the file's).
    """
    setup = setup or {}
    where = str(setup_path) if setup_path is not None else "set-up file"
    values, sources = {}, {}
    for name in {*given, *setup, *defaults}:
        g = given.get(name)
        if name == "piv":
            from drumpiv.piv.config import merge_piv_tables

            # key by key once both are in drumpiv's names (windowsizes over window_sizes)
            merged = (merge_piv_tables(setup.get("piv"), g) if setup.get("piv") and g
                      else (g or setup.get("piv") or {}))
            values[name] = merged
            sources[name] = ("command line" if g else where if setup.get("piv") else "default")
            continue
        if g is not None:
            values[name], sources[name] = g, "command line"
        elif name in setup:
            values[name], sources[name] = setup[name], where
        else:
            values[name], sources[name] = defaults.get(name), "default"
    return values, sources


#: ``analyze`` options -> AnalyzeSettings fields, for the options a set-up file can give (the
#: others map one to one and are never in a set-up file).
_FIELD_OF = {"drum_diameter": "drum_diameter_m", "grain_diameter": "grain_diameter_m",
             "omega_rpm": "omega_rad_s"}
def settings_fields(options: dict) -> dict:
    """Options in the command line's names and units (:func:`read_setup`'s) as
    :class:`~drumpiv.pipeline.settings.AnalyzeSettings` fields: ``omega_rpm`` to
    ``omega_rad_s``, the diameters to ``*_m``, paths to strings; None values dropped."""
    from drumpiv.units import rpm_to_rad_s

    out = {}
    for name, value in options.items():
        if value is None:
            continue
        if name == "omega_rpm":
            value = rpm_to_rad_s(value)
        elif name in ("calibration", "mask"):
            value = str(value)
        out[_FIELD_OF.get(name, name)] = value
    return out


#: What an analyze option is when neither the command line nor the file gives it.
ANALYZE_DEFAULTS = {"k": 1.0, "xi": 2.0, "rotation": "auto", "slice_width_d": 6.0, "bin_d": 0.5,
                    "mode": "pairs", "piv": {}}


def analyze_settings(options: dict, *, videos=(), setup: str | os.PathLike | None = None,
                     cwd: str | os.PathLike | None = None, use_setup: bool = True, **fields):
    """The :class:`~drumpiv.pipeline.settings.AnalyzeSettings` of an ``analyze`` run.

    Parameters
    ----------
    options : dict
        The options as typed, in the command line's names and units (``grain_diameter`` m,
        ``omega_rpm`` rpm, ``calibration`` a path, ``piv`` a table ...; None = not typed).
        Names that are AnalyzeSettings fields pass through.
    videos : sequence of path-like
        Where the set-up file is looked for (:func:`find_setup`).
    setup : path-like, optional
        The set-up file to use (``--setup``); otherwise the one found, if any.
    use_setup : bool
        False: no set-up file at all (the options and the defaults only).
    **fields
        AnalyzeSettings fields no set-up file gives (``pair_gap``, ``jobs`` ...), as they are.

    Returns
    -------
    (AnalyzeSettings, Path or None)
        The settings, with ``sources`` saying where each came from, and the set-up file used.
    """
    from drumpiv.pipeline.settings import AnalyzeSettings

    path = Path(setup) if setup is not None else (find_setup(videos, cwd=cwd) if use_setup
                                                   else None)
    file_values = read_setup(path) if path is not None else {}
    values, sources = merge_options(options, file_values, ANALYZE_DEFAULTS, setup_path=path)
    kw = settings_fields(values)
    where = {_FIELD_OF.get(n, n): s for n, s in sources.items() if s != "default"}
    defaults = {f.name: f.default for f in dataclasses.fields(AnalyzeSettings)}
    where.update({k: "command line" for k, v in fields.items() if v != defaults.get(k)})
    return AnalyzeSettings(**kw, **fields, sources=where), path


#: The options ``drumpiv calibrate`` takes from a set-up file.
CALIBRATE_OPTIONS = ("drum_diameter", "grain_diameter", "mask")


def calibrate_options(options: dict, *, video, setup: str | os.PathLike | None = None,
                      cwd: str | os.PathLike | None = None) -> tuple[dict, Path | None]:
    """``drumpiv calibrate``'s options with the set-up file's beneath them (the drum and grain
    diameters, the mask); the file's own ``calibration``, likely the one being made, need not
    exist yet. Returns ``(values, set-up file or None)``."""
    path = Path(setup) if setup is not None else find_setup([video], cwd=cwd)
    file_values = read_setup(path, check_files=False) if path is not None else {}
    file_values = {k: v for k, v in file_values.items() if k in CALIBRATE_OPTIONS}
    values, _ = merge_options(options, file_values, {}, setup_path=path)
    return values, path


def _toml_value(v) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(float(v))


def write_setup(folder: str | os.PathLike, *, drum_diameter_m: float, grain_diameter_m: float,
                calibration: str | os.PathLike | None = None, k: float | None = None,
                force: bool = False) -> Path:
    """Write ``folder/drumpiv.toml`` (``drumpiv init``); returns its path.

    ``calibration`` is stored relative to the folder when it lies in it, or one folder up
    (``../calibration/x.toml``: the set-up and its calibration move together), else absolute.
    ``k`` is written only when given (analyze's default is 1). Refuses (InputError) to
    overwrite a set-up file unless ``force``.
    """
    folder = Path(folder)
    for name, v in (("--drum-diameter", drum_diameter_m), ("--grain-diameter", grain_diameter_m)):
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise InputError(f"{name} must be > 0 m, got {v}")
    if k is not None and not k > 0:
        raise InputError(f"--k must be > 0, got {k}")
    if not folder.is_dir():
        raise InputError(f"{folder}: no such folder")
    path = folder / SETUP_NAME
    if path.exists() and not force:
        raise InputError(f"{path} exists; --force to overwrite it")
    lines = [
        "# drumpiv set-up: what stays the same for every video of this drum (docs/setup.md).",
        "# The command line overrides any of it; drumpiv finds this file in a video's folder",
        "# or a parent folder, then in the current folder (or: --setup FILE).",
        f'format = "{FORMAT}"',
        "",
        "[drum]",
        f"inner_diameter_m = {_toml_value(drum_diameter_m)}",
        "# omega_rpm = 4.0        # the motor's speed; checked against the one measured",
        "",
        "[grains]",
        f"diameter_m = {_toml_value(grain_diameter_m)}",
        "",
        "[model]",
        f"k = {_toml_value(k)}" if k is not None else "# k = 1.0                # the default",
        "xi = 2.0",
    ]
    if calibration is not None:
        cal = Path(calibration).resolve()
        if not cal.is_file():
            raise InputError(f"--calibration {calibration}: no such file")
        try:
            rel = Path(os.path.relpath(cal, folder.resolve())).as_posix()
        except ValueError:  # another drive (Windows)
            rel = cal.as_posix()
        if rel.startswith("../.."):  # far away: where it is, not how to walk there
            rel = cal.as_posix()
        lines += ["", "[camera]", f"calibration = {_toml_value(rel)}"]
    from drumpiv.io import atomic_path

    with atomic_path(path) as tmp:  # whole or not at all
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
