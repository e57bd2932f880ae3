"""`drumpiv batch`: a campaign, from a manifest to the results table, the global k and figures.

A campaign is a manifest (CSV, one row per video: ``video, eta, omega_rpm, repeat`` and optionally
``calibration, drum_diameter_m, grain_diameter_m, notes``) plus a batch-level TOML of the settings
shared by every run (any field of :class:`drumpiv.pipeline.settings.AnalyzeSettings`, a ``[piv]``
table
for the PIV settings). The chain, each step a plain function:

1. :func:`load_campaign` — read and check the manifest and the config *before anything runs*:
   a missing column, a duplicate (eta, Omega, repeat), a missing file or a bad setting are all
   listed at once in one :class:`~drumpiv.errors.InputError`.
2. :func:`measure_campaign` — every video measured once
(:func:`drumpiv.pipeline.measure.measure_video`)
   on an :class:`~drumpiv.campaign.executors.Executor` (local processes or dask.distributed, the
   same code
   path). Each result is cached under ``OUT/cache`` by a checksum of the video and of the settings
   that change the measurement (:class:`RunCache`), so a re-run measures only what is new or what a
   changed setting invalidated. Cache entries are written into a temporary folder and renamed into
   place, so Ctrl-C can never leave a half entry that looks done. A failure in one video is
   recorded (video, stage, message) and the others go on.
3. :func:`aggregate` — repeats combined per (eta, Omega) as ``analyze`` does
   (:func:`drumpiv.pipeline.combine.combine_runs`); runs not in the rolling regime excluded and
   listed with
   the reason (unless ``include_non_rolling``); k fitted once over all kept conditions
   (:func:`drumpiv.model.fit.fit_global_k`, the paper's procedure: minimum of the summed
   residuals), or
   imposed; then z_s and lambda per condition with that k and xi (Section IV).
4. :func:`write_batch_outputs` — ``results.csv``, ``results.nc``, ``global_fit.json``,
   ``failed.csv``, ``excluded.csv``, ``runs.csv``, ``figures/*.png`` and ``report.md``.

:func:`run_batch` chains the four; :func:`plan_campaign` is the dry run (what would be measured and
how long it should take, from the speed measured by earlier runs in the cache).
"""

from __future__ import annotations

import json
import logging
import math
import os
import pickle
import shutil
import time
import tomllib
import traceback
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import pandas as pd

from drumpiv import __version__
from drumpiv.campaign.executors import Executor, SerialExecutor
from drumpiv.errors import DrumpivError, InputError
from drumpiv.pipeline.settings import AnalyzeSettings
from drumpiv.units import rpm_to_rad_s

log = logging.getLogger(__name__)

__all__ = [
    "REQUIRED_COLUMNS",
    "OPTIONAL_COLUMNS",
    "RESULT_COLUMNS",
    "Campaign",
    "RunRecord",
    "BatchResult",
    "StageError",
    "read_manifest",
    "read_batch_config",
    "run_settings",
    "load_campaign",
    "RunCache",
    "measure_run",
    "measure_campaign",
    "aggregate",
    "fit_points",
    "fit_one_condition",
    "results_table",
    "to_xarray",
    "write_batch_outputs",
    "run_batch",
    "exit_code",
    "library_versions",
    "plan_campaign",
]

REQUIRED_COLUMNS = ("video", "eta", "repeat")
# omega_rpm: the drum speed as labelled; blank or absent, the speed measured on each video
# (issue #20), which is checked against the label when there is one
OPTIONAL_COLUMNS = ("omega_rpm", "calibration", "drum_diameter_m", "grain_diameter_m", "notes",
                    "theta_deg", "images")
RESULT_COLUMNS = (
    "eta", "omega_rpm", "n_repeats", "theta_deg", "theta_std_deg", "H_m", "k", "xi", "z_s_m",
    "lambda_m", "z0_m", "lambda_over_H", "z0_over_H", "rmse_m_s", "regime",
)

# Settings that change what a video measures. The others (the fit's k, xi and z range, the worker
# count, the regime filter) act after the measurement, so changing them re-uses the cache.
_NOT_MEASUREMENT = frozenset(
    {"k", "xi", "jobs", "fit_z_min_h", "fit_z_max_h", "include_non_rolling", "sources"}
)
# The dry run's time model: per video a fixed cost (opening, drum, rotation sampling) plus the
# pairs x pixels at a speed per worker. Before the cache has any record, the speed measured on
# this project's 2-core machine with others at work: 14-18 pairs/s of 720p per worker.
DEFAULT_PX_PAIRS_PER_S = 1.5e7
VIDEO_OVERHEAD_S = 1.0
_CACHE_FORMAT = 1


# --------------------------------------------------------------------------------------------
# Step 1: manifest and config
# --------------------------------------------------------------------------------------------


def _blank(v) -> bool:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return True
    return isinstance(v, str) and not v.strip()


def read_manifest(path: str | os.PathLike, *, check_files: bool = True) -> pd.DataFrame:
    """Read and check a campaign manifest; every problem is reported at once.

    Parameters
    ----------
    path : path-like
        CSV with the columns ``video, eta, omega_rpm, repeat`` and optionally ``calibration,
        drum_diameter_m, grain_diameter_m, notes`` (and ``theta_deg``, ``images`` for imported
        PIV vector files). Other columns are kept untouched.
    check_files : bool
        Check that every video (and calibration file) exists.

    Returns
    -------
    pandas.DataFrame
        One row per video, in manifest order, with ``video`` and ``calibration`` resolved to
        absolute paths (relative paths are relative to the manifest's folder), ``eta`` and
        ``omega_rpm`` as floats, ``repeat`` as given, ``line`` the CSV line number and
        ``video_given`` the path as written.

    Raises
    ------
    InputError
        Missing file or column, empty manifest, a non-numeric or negative eta/omega, a blank
        required cell, duplicate (eta, omega_rpm, repeat), missing video or calibration file.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such manifest file")
    try:
        table = pd.read_csv(path, dtype={"video": str, "calibration": str, "notes": str},
                            skipinitialspace=True, comment="#")
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a readable CSV manifest ({exc})") from None
    table.columns = [str(c).strip() for c in table.columns]
    problems = []
    missing = [c for c in REQUIRED_COLUMNS if c not in table.columns]
    if missing:
        problems.append(
            f"missing column(s) {', '.join(missing)} "
            f"(a manifest needs {', '.join(REQUIRED_COLUMNS)})"
        )
    if table.empty:
        problems.append("the manifest has no rows")
    if problems:
        raise InputError(f"{path}: " + "; ".join(problems))
    base = path.resolve().parent
    table = table.copy()
    if "omega_rpm" not in table.columns:
        table["omega_rpm"] = np.nan  # measured on each video
    table.insert(0, "line", np.arange(2, len(table) + 2))  # line 1 is the header
    table["video_given"] = table["video"]
    raw_table = table.copy()
    for col in ("eta", "omega_rpm", "drum_diameter_m", "grain_diameter_m", "theta_deg"):
        if col in table.columns:
            num = pd.to_numeric(table[col], errors="coerce")
            for line, raw, v in zip(table["line"], table[col], num, strict=True):
                if not _blank(raw) and not np.isfinite(v):
                    problems.append(f"line {line}: {col} = {raw!r} is not a number")
            table[col] = num.astype(float)
    for line, row, raw_row in zip(table["line"], table.to_dict("records"),
                                  raw_table.to_dict("records"), strict=True):
        for col in REQUIRED_COLUMNS:
            if _blank(raw_row[col]):
                problems.append(f"line {line}: {col} is empty")
        if np.isfinite(row["omega_rpm"]) and row["omega_rpm"] < 0:
            problems.append(
                f"line {line}: omega_rpm must be >= 0 (a magnitude), got {row['omega_rpm']}"
            )
    table["repeat"] = [str(r).strip() if not _blank(r) else r for r in table["repeat"]]
    key = table[["eta", "omega_rpm", "repeat"]].astype(str)
    dup = key.duplicated(keep=False) & table["eta"].notna()
    for _, grp in table[dup].groupby(["eta", "omega_rpm", "repeat"], sort=False):
        lines = ", ".join(str(x) for x in grp["line"])
        r = grp.iloc[0]
        problems.append(
            f"lines {lines}: duplicate condition eta={r['eta']:g}, omega_rpm={r['omega_rpm']:g}, "
            f"repeat={r['repeat']}" + ("" if np.isfinite(r["omega_rpm"]) else
                                       " (no omega_rpm: one speed per eta)")
        )

    def _resolve(v):
        if _blank(v):
            return None
        p = Path(str(v).strip()).expanduser()
        return str(p if p.is_absolute() else (base / p))

    table["video"] = [_resolve(v) for v in table["video"]]
    for col in ("calibration", "images"):
        if col in table.columns:
            table[col] = [_resolve(v) for v in table[col]]
    if check_files:
        # (pandas may store a blank cell as NaN in a string column: _blank, not "is None")
        for line, v in zip(table["line"], table["video"], strict=True):
            if not _blank(v) and not Path(v).exists():
                problems.append(f"line {line}: video {v} does not exist")
        if "calibration" in table.columns:
            for line, v in zip(table["line"], table["calibration"], strict=True):
                if not _blank(v) and not Path(v).is_file():
                    problems.append(f"line {line}: calibration file {v} does not exist")
    if problems:
        raise InputError(
            f"{path}: the manifest cannot be run ({len(problems)} problem(s)):\n  - "
            + "\n  - ".join(problems)
        )
    return table.reset_index(drop=True)


_SETTING_FIELDS = {f.name for f in fields(AnalyzeSettings)}


def read_batch_config(path: str | os.PathLike | None) -> dict:
    """Read the batch-level TOML of shared settings.

    Parameters
    ----------
    path : path-like or None
        A TOML file whose keys are :class:`~drumpiv.pipeline.settings.AnalyzeSettings` fields (e.g.
        ``grain_diameter_m = 0.006``, ``drum_diameter_m = 0.5``, ``slice_width_d = 6``,
        ``k = 1.0`` to impose k) and an optional ``[piv]`` table of PIV settings. ``omega_rpm``
        comes from the manifest, not from here. A relative ``calibration`` is relative to the
        TOML's folder.

    Returns
    -------
    dict
        The settings (empty for ``None``).

    Raises
    ------
    InputError
        Missing or malformed file, unknown keys (all listed).
    """
    if path is None:
        return {}
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such config file")
    try:
        cfg = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None
    cfg = dict(cfg.get("analyze", {}), **{k: v for k, v in cfg.items() if k != "analyze"})
    bad = sorted(k for k in cfg
                 if (k not in _SETTING_FIELDS and k != "piv_import") or k == "omega_rad_s")
    if bad:
        raise InputError(
            f"{path}: unknown setting(s) {', '.join(bad)} (the drum speed comes from the "
            "manifest's "
            f"omega_rpm; known settings: {', '.join(sorted(_SETTING_FIELDS - {'omega_rad_s'}))})"
        )
    for table_key in ("piv", "piv_import"):
        if table_key in cfg and not isinstance(cfg[table_key], dict):
            raise InputError(f"{path}: '{table_key}' must be a table ([{table_key}])")
    for key in ("calibration", "mask"):  # files named in the config: relative to its folder
        if cfg.get(key):
            p = Path(cfg[key]).expanduser()
            cfg[key] = str(p if p.is_absolute() else path.resolve().parent / p)
    return cfg


def run_settings(row: dict, config: dict, setup: dict | None = None, *,
                 config_name: str = "config", setup_name: str = "set-up file") -> AnalyzeSettings:
    """The settings of one manifest row: the set-up file's (``setup``, AnalyzeSettings fields,
    :func:`setup_fields`), the config over them, the row's own columns over both.

    The drum speed is the row's ``omega_rpm``, else the set-up file's, else none (measured on
    the video). Without a grain diameter anywhere, it is estimated from the video. The batch
    parallelises over videos, so each video is measured by one worker (``jobs=1``).
    ``settings.sources`` says where each value came from.
    """
    setup = dict(setup or {})
    omega = setup.pop("omega_rad_s", None)
    kw = {k: v for k, v in config.items() if k not in ("jobs", "piv_import")}
    sources = {k: setup_name for k in setup}
    sources.update({k: config_name for k in kw})
    kw = {**setup, **kw}
    if "piv" in setup and "piv" in config:  # key by key, the config's over the file's
        from drumpiv.piv.config import merge_piv_tables

        kw["piv"] = merge_piv_tables(setup["piv"], config["piv"])
    for col in ("calibration", "drum_diameter_m", "grain_diameter_m"):
        v = row.get(col)
        if not _blank(v):
            kw[col] = v
            sources[col] = "manifest"
    if not _blank(row.get("omega_rpm")):
        kw["omega_rad_s"] = rpm_to_rad_s(float(row["omega_rpm"]))
        sources["omega_rad_s"] = "manifest"
    elif omega is not None:
        kw["omega_rad_s"] = omega
        sources["omega_rad_s"] = setup_name
    kw["jobs"] = 1
    return AnalyzeSettings(**kw, sources=sources)


def setup_fields(setup: dict) -> dict:
    """A set-up file's options (:func:`drumpiv.campaign.setup.read_setup`) as AnalyzeSettings
    fields for a batch. Its ``k`` is left out: a batch fits k over the campaign, unless the
    config or ``--k`` imposes one."""
    from drumpiv.campaign.setup import settings_fields

    out = settings_fields(setup)
    out.pop("k", None)
    return out


@dataclass
class Campaign:
    """A checked manifest and the settings of each of its rows."""

    manifest_path: Path | None
    table: pd.DataFrame
    config: dict
    settings: list[AnalyzeSettings]
    options: list[dict] = field(default_factory=list)  # per row: PIV-import options, or {}
    setup_path: Path | None = None  # the set-up file read (drumpiv.toml), if any

    @property
    def k_imposed(self) -> float | None:
        return float(self.config["k"]) if "k" in self.config else None


def load_campaign(
    manifest: str | os.PathLike, config: str | os.PathLike | dict | None = None,
    *, check_files: bool = True, setup: str | os.PathLike | None = None,
    use_setup: bool = True,
) -> Campaign:
    """Read the manifest, the set-up file and the config and check every row's settings, all
    before any work.

    The set-up file is ``setup``, else the ``drumpiv.toml`` found for the manifest (its folder
    or a parent, then the current folder; :func:`drumpiv.campaign.setup.find_setup`), unless
    ``use_setup`` is False.

    Raises
    ------
    InputError
        Every problem of the manifest, or every row whose settings are refused, listed at once.
    """
    from drumpiv.campaign.setup import find_setup, read_setup

    cfg = config if isinstance(config, dict) else read_batch_config(config)
    table = read_manifest(manifest, check_files=check_files)
    from drumpiv.pipeline import vectors as piv_import

    setup_path = Path(setup) if setup is not None else (
        find_setup([manifest]) if use_setup else None)
    base = setup_fields(read_setup(setup_path)) if setup_path is not None else {}
    if "xi" in base and "xi" not in cfg:
        cfg = {**cfg, "xi": base["xi"]}  # the campaign's xi (the fit reads the config's)
    cfg_name = str(config) if config is not None and not isinstance(config, dict) else "config"
    problems, settings, options = [], [], []
    for row in table.to_dict("records"):
        try:
            settings.append(run_settings(row, cfg, base, config_name=cfg_name,
                                         setup_name=str(setup_path)))
        except (InputError, TypeError) as exc:
            problems.append(f"line {row['line']} ({row['video_given']}): {exc}")
        opt = {}
        if row["video"] and piv_import.is_vector_source(row["video"]):
            opt = dict(cfg.get("piv_import", {}))
            if not _blank(row.get("theta_deg")):
                opt["theta_deg"] = float(row["theta_deg"])
            if not _blank(row.get("images")):
                opt["images"] = row["images"]
            try:
                piv_import.ImportOptions.from_dict(opt)
            except (InputError, TypeError) as exc:
                problems.append(f"line {row['line']} ({row['video_given']}): {exc}")
        options.append(opt)
    if problems:
        raise InputError(
            f"{manifest}: the manifest cannot be run ({len(problems)} problem(s)):\n  - "
            + "\n  - ".join(problems)
        )
    return Campaign(Path(manifest), table, cfg, settings, options, setup_path)


# --------------------------------------------------------------------------------------------
# Step 2: measure every video once (cache, executor, failures)
# --------------------------------------------------------------------------------------------


class StageError(DrumpivError):
    """A failure of one run, with the stage where it happened (``read``, ``measure``, ...)."""

    def __init__(self, stage: str, message: str):
        super().__init__(message)
        self.stage = stage


# The modules whose code decides what a video measures: their source is part of the cache key,
# so a change in the measuring code (not in the plots or the fit) redoes the measurements.
_MEASURING_MODULES = ("pipeline", "video", "geometry", "surface", "piv", "_correlation",
                      "_shear_pair", "profile", "calibration", "piv_import")
_FINGERPRINT: list[str] = []


def code_fingerprint() -> str:
    """SHA-256 (16 hex digits) of the source of the measuring modules of this drumpiv."""
    import hashlib

    if not _FINGERPRINT:
        h = hashlib.sha256(__version__.encode())
        pkg = Path(__file__).resolve().parent
        for name in _MEASURING_MODULES:
            f = pkg / f"{name}.py"
            if f.is_file():
                h.update(name.encode())
                h.update(f.read_bytes())
        _FINGERPRINT.append(h.hexdigest()[:16])
    return _FINGERPRINT[0]


# The libraries whose code decides what a video measures (decoding, correlation, fits, filters):
# an upgrade of any of them may change the numbers, so their versions are part of the cache key.
# (import name, distribution name) -- the distribution's metadata is read, so nothing is imported.
_MEASURING_LIBRARIES = (("numpy", "numpy"), ("scipy", "scipy"), ("cv2", "opencv-python-headless"),
                        ("openpiv", "openpiv"), ("skimage", "scikit-image"))
_OPENCV_DISTRIBUTIONS = ("opencv-python-headless", "opencv-python", "opencv-contrib-python",
                         "opencv-contrib-python-headless")
_LIBRARY_VERSIONS: dict[str, str] = {}


def _distribution_version(names: Sequence[str]) -> str:
    from importlib import metadata

    for name in names:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return "not installed"


def library_versions() -> dict[str, str]:
    """Versions of drumpiv and of the libraries that shape a measurement (part of the cache key).

    Returns
    -------
    dict
        ``{"drumpiv": ..., "numpy": ..., "scipy": ..., "cv2": ..., "openpiv": ...,
        "skimage": ...}``; ``"not installed"`` for a missing one.
    """
    if not _LIBRARY_VERSIONS:
        _LIBRARY_VERSIONS["drumpiv"] = __version__
        for module, dist in _MEASURING_LIBRARIES:
            names = _OPENCV_DISTRIBUTIONS if module == "cv2" else (dist,)
            _LIBRARY_VERSIONS[module] = _distribution_version(names)
    return dict(_LIBRARY_VERSIONS)


def _measure_id(measure: Callable) -> str:
    name = getattr(measure, "__qualname__", repr(measure))
    return f"{getattr(measure, '__module__', '?')}.{name}"


def measurement_settings(settings: AnalyzeSettings) -> dict:
    """The settings that change what a video measures (the cache key's part of the settings)."""
    d = {k: v for k, v in asdict(settings).items() if k not in _NOT_MEASUREMENT}
    return json.loads(json.dumps(d, sort_keys=True, default=str))


class RunCache:
    """Per-video results under ``root``, keyed by the video's checksum and the settings.

    Layout: ``root/runs/<key>/`` holds ``result.pkl`` (the
    :class:`~drumpiv.pipeline.measure.VideoResult`
    to reload), ``entry.json`` (video, checksum, settings, timings: readable), ``profile.csv`` and
    ``surface.csv`` (to look at without Python). An entry is built in a temporary folder and
    renamed into place, so an entry either is complete or does not exist. ``checksums.json``
    remembers each video's SHA-256 by (size, modification time) so a re-run does not re-read every
    video; ``speed.json`` keeps the measuring speeds of earlier runs for the dry run.

    Parameters
    ----------
    root : path-like
        The cache folder (``OUT/cache`` for ``drumpiv batch``).
    """

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        self.runs = self.root / "runs"
        self.runs.mkdir(parents=True, exist_ok=True)
        self._sums_path = self.root / "checksums.json"
        self._sums = self._read_json(self._sums_path, {})

    @staticmethod
    def _read_json(path, default):
        try:
            return json.loads(Path(path).read_text())
        except (OSError, ValueError):
            return default

    def video_sha256(self, path: str | os.PathLike) -> str:
        """SHA-256 of a video (or image folder), remembered by size and modification time."""
        from drumpiv.io import file_sha256, write_json

        p = Path(path).resolve()
        st = p.stat()
        sig = [st.st_size, st.st_mtime_ns]
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if f.is_file())
            sig = [len(files), max((f.stat().st_mtime_ns for f in files), default=0)]
        known = self._sums.get(str(p))
        if known and known.get("sig") == sig:
            return known["sha256"]
        sha = file_sha256(p)
        self._sums[str(p)] = {"sig": sig, "sha256": sha}
        write_json(self._sums_path, self._sums)
        return sha

    def key(self, video_sha256: str, settings: AnalyzeSettings, measure: Callable,
            options: dict | None = None) -> str:
        """The cache key of one run: video checksum + measurement settings + code identity.

        The code identity is the measuring function's name, :func:`library_versions` (drumpiv,
        numpy, scipy, OpenCV, OpenPIV, scikit-image) and :func:`code_fingerprint` (the source of
        the measuring modules), so an upgrade of any of them measures again.
        """
        import hashlib

        calib_sha = ""
        if settings.calibration:
            from drumpiv.io import file_sha256

            calib_sha = file_sha256(settings.calibration)
        blob = json.dumps(
            {"video": video_sha256, "settings": measurement_settings(settings),
             "calibration_sha256": calib_sha, "measure": _measure_id(measure),
             "options": options or {},
             "versions": library_versions(), "code": code_fingerprint(),
             "format": _CACHE_FORMAT},
            sort_keys=True,
        )
        return hashlib.sha256(blob.encode()).hexdigest()[:32]

    def path(self, key: str) -> Path:
        return self.runs / key

    def load(self, key: str):
        """The cached result of ``key``, or None (also when the entry cannot be read back)."""
        f = self.path(key) / "result.pkl"
        if not f.is_file():
            return None
        try:
            with open(f, "rb") as fh:
                return pickle.load(fh)
        except Exception:  # noqa: BLE001 - an unreadable entry (older code) is just a miss
            return None

    def store(self, key: str, result, entry: dict) -> Path:
        """Write one entry atomically (temporary folder, then rename). Returns its folder."""
        from drumpiv.io import to_jsonable

        final = self.path(key)
        tmp = self.runs / f".{key}.{os.getpid()}.{time.monotonic_ns()}.part"
        tmp.mkdir(parents=True)
        try:
            prof = getattr(result, "profile", None)
            if prof is not None and hasattr(prof, "to_frame"):
                prof.to_frame().to_csv(tmp / "profile.csv", index=False, float_format="%.9g")
            surf = getattr(result, "surface", None)
            if isinstance(surf, pd.DataFrame):
                surf.to_csv(tmp / "surface.csv", index=False, float_format="%.9g")
            with open(tmp / "result.pkl", "wb") as fh:
                pickle.dump(result, fh, protocol=pickle.HIGHEST_PROTOCOL)
            (tmp / "entry.json").write_text(json.dumps(to_jsonable(entry), indent=2) + "\n")
            try:
                os.rename(tmp, final)
            except OSError:  # the same entry finished meanwhile (another batch): keep that one
                if not (final / "result.pkl").is_file():
                    raise
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
        return final

    def clean_partial(self) -> int:
        """Remove temporary folders an interrupted run left behind. Returns how many."""
        n = 0
        for p in self.runs.glob(".*.part"):
            shutil.rmtree(p, ignore_errors=True)
            n += 1
        return n

    # -- the speed record of the dry run -----------------------------------------------------
    def record_speed(self, n_pairs: int, shape, seconds: float) -> None:
        """Remember how fast a run was measured (pixel-pairs per second per worker)."""
        from drumpiv.io import write_json

        if not (n_pairs > 0 and seconds > 0):
            return
        rec = self._read_json(self.root / "speed.json", {"px_pairs_per_s": []})
        h, w = (int(shape[0]), int(shape[1])) if shape is not None else (0, 0)
        if h * w == 0:
            return
        work_s = max(seconds - VIDEO_OVERHEAD_S, 0.25 * seconds)
        rec["px_pairs_per_s"] = (rec.get("px_pairs_per_s", []) + [n_pairs * h * w / work_s])[-50:]
        rec["runs"] = (rec.get("runs", []) + [[int(n_pairs), h, w, float(seconds)]])[-50:]
        write_json(self.root / "speed.json", rec)

    def speed(self) -> tuple[float, str]:
        """Pixel-pairs per second per worker, and where the number comes from."""
        rec = self._read_json(self.root / "speed.json", {}).get("px_pairs_per_s", [])
        if rec:
            return float(np.median(rec)), f"median of {len(rec)} earlier run(s) in this cache"
        return DEFAULT_PX_PAIRS_PER_S, "default estimate (no run measured in this cache yet)"


def measure_run(path: str, settings: AnalyzeSettings, options: dict | None = None):
    """Measure one video in this process (no pool), naming the stage that fails.

    Parameters
    ----------
    path : str
        A video file or an image folder, or a PIV vector file/folder
        (:mod:`drumpiv.pipeline.vectors`).
    settings : AnalyzeSettings
    options : dict, optional
        PIV-import options (:class:`drumpiv.pipeline.vectors.ImportOptions`) for vector files.

    Returns
    -------
    drumpiv.pipeline.measure.VideoResult

    Raises
    ------
    StageError
        ``read`` (the file cannot be opened or is truncated), ``measure`` (drum, surface or PIV).
    """
    from drumpiv.camera.video import open_frames
    from drumpiv.pipeline import vectors as piv_import
    from drumpiv.pipeline.measure import measure_video

    if piv_import.is_vector_source(path):
        try:
            return piv_import.measure_vectors(path, settings, options or {})
        except DrumpivError as exc:
            raise StageError("import", str(exc)) from None
    try:
        src = open_frames(path, fps=settings.fps, start_s=settings.start_s,
                          duration_s=settings.duration_s, allow_truncated=settings.allow_truncated)
        src.close()
    except DrumpivError as exc:
        raise StageError("read", str(exc)) from None
    try:
        return measure_video(path, replace(settings, jobs=max(1, settings.jobs)), executor=None)
    except DrumpivError as exc:
        raise StageError("measure", str(exc)) from None


@dataclass
class _Task:
    index: int
    video: str
    settings: AnalyzeSettings
    measure: Callable
    options: dict = field(default_factory=dict)


@dataclass
class _TaskResult:
    index: int
    result: object = None
    stage: str = ""
    message: str = ""
    seconds: float = 0.0


def _run_task(task: _Task) -> _TaskResult:
    """One video on a worker: never raises for a bad input, hands the failure back instead."""
    t0 = time.perf_counter()
    try:
        extra = {"options": task.options} if task.options else {}
        res = task.measure(task.video, task.settings, **extra)
        return _TaskResult(task.index, res, seconds=time.perf_counter() - t0)
    except StageError as exc:
        return _TaskResult(task.index, None, exc.stage, str(exc), time.perf_counter() - t0)
    except DrumpivError as exc:
        return _TaskResult(task.index, None, "measure", str(exc), time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001 - a bug on one video must not stop the batch
        tb = traceback.format_exception_only(type(exc), exc)[-1].strip()
        return _TaskResult(task.index, None, "internal", f"internal error: {tb}",
                           time.perf_counter() - t0)


@dataclass
class RunRecord:
    """What happened to one manifest row."""

    index: int
    video: str
    eta: float
    omega_rpm: float
    repeat: object
    status: str  # "measured", "cached" or "failed"
    result: object = None  # VideoResult
    stage: str = ""
    message: str = ""
    seconds: float = 0.0
    cache_key: str = ""


def measure_campaign(
    campaign: Campaign,
    cache: RunCache,
    *,
    executor: Executor | None = None,
    measure: Callable | None = None,
    progress: Callable[[RunRecord, int, int], None] | None = None,
) -> list[RunRecord]:
    """Measure every video of the campaign once, re-using the cache.

    Parameters
    ----------
    campaign : Campaign
    cache : RunCache
    executor : Executor, optional
        Where the videos are measured (default: in this process).
    measure : callable, optional
        ``measure(path, settings) -> VideoResult``, a picklable module-level function (default
        :func:`measure_run`); tests inject stand-ins here.
    progress : callable, optional
        Called as ``progress(record, done, total)`` after each video.

    Returns
    -------
    list of RunRecord
        In manifest order. Failures are records with ``status="failed"`` (stage and message),
        never exceptions.

    Notes
    -----
    Each result is written to the cache in this process as soon as it arrives, so an interrupted
    batch keeps everything finished before the interrupt.
    """
    measure = measure or measure_run
    executor = executor or SerialExecutor()
    cache.clean_partial()
    table = campaign.table
    records: list[RunRecord | None] = [None] * len(table)
    todo: list[_Task] = []
    keys = {}
    total = len(table)
    done = 0
    for i, row in enumerate(table.to_dict("records")):
        base = dict(index=i, video=row["video"], eta=row["eta"], omega_rpm=row["omega_rpm"],
                    repeat=row["repeat"])
        try:
            sha = cache.video_sha256(row["video"])
        except OSError as exc:
            records[i] = RunRecord(**base, status="failed", stage="read",
                                   message=f"{row['video']}: cannot read ({exc})")
            continue
        opts = campaign.options[i] if campaign.options else {}
        key = cache.key(sha, campaign.settings[i], measure, opts)
        keys[i] = (key, sha)
        hit = cache.load(key)
        if hit is not None:
            log.info("%s: from the cache (%s)", row["video"], key)
            records[i] = RunRecord(**base, status="cached", result=hit, cache_key=key)
            done += 1
            if progress:
                progress(records[i], done, total)
        else:
            log.debug("%s: not in the cache (key %s), to measure", row["video"], key)
            todo.append(_Task(i, row["video"], campaign.settings[i], measure, opts))
    for rec in records:
        if rec is not None and rec.status == "failed":
            done += 1
            if progress:
                progress(rec, done, total)
    # Fewer videos than local workers (one condition's repeats on a big machine): the spare
    # cores measure chunks of each video. The result does not depend on it (pipeline merges
    # the chunks in order) and ``jobs`` is not part of the cache key.
    if getattr(executor, "name", "") == "local" and 0 < len(todo) < executor.n_workers:
        per_video = executor.n_workers // len(todo)
        for t in todo:
            t.settings = replace(t.settings, jobs=per_video)
    for out in executor.map_unordered(_run_task, todo):
        task = todo[out.index]
        i = task.index
        row = table.iloc[i]
        base = dict(index=i, video=task.video, eta=float(row["eta"]),
                    omega_rpm=float(row["omega_rpm"]), repeat=row["repeat"])
        if not out.ok:  # the worker itself died (pickling, a killed process)
            records[i] = RunRecord(**base, status="failed", stage="worker",
                                   message=f"{type(out.error).__name__}: {out.error}")
        elif out.result.result is None:
            r = out.result
            records[i] = RunRecord(**base, status="failed", stage=r.stage, message=r.message,
                                   seconds=r.seconds)
        else:
            r = out.result
            key, sha = keys[i]
            res = r.result
            if hasattr(res, "sha256") and not getattr(res, "sha256", ""):
                res.sha256 = sha
            n_pairs = int(getattr(res, "n_pairs", 0) or 0)
            shape = getattr(res, "shape", None)
            entry = {
                "video": task.video, "sha256": sha, "eta": base["eta"],
                "omega_rpm": base["omega_rpm"], "repeat": str(base["repeat"]),
                "settings": asdict(task.settings), "measure": _measure_id(measure),
                "drumpiv_version": __version__, "code_fingerprint": code_fingerprint(),
                "library_versions": library_versions(),
                "seconds": r.seconds, "n_pairs": n_pairs,
                "created_unix_s": time.time(),
            }
            cache.store(key, res, entry)
            cache.record_speed(n_pairs, shape, r.seconds)
            records[i] = RunRecord(**base, status="measured", result=res, seconds=r.seconds,
                                   cache_key=key)
            log.info("%s: measured in %.1f s, cached as %s", task.video, r.seconds, key)
        if records[i].status == "failed":
            log.warning("%s failed (%s): %s", task.video, records[i].stage, records[i].message)
        done += 1
        if progress:
            progress(records[i], done, total)
    return records  # type: ignore[return-value]


# --------------------------------------------------------------------------------------------
# Step 3: conditions, global k, per-condition fits
# --------------------------------------------------------------------------------------------


@dataclass
class BatchResult:
    """Everything a batch gives; :func:`write_batch_outputs` turns it into files."""

    results: pd.DataFrame  # one row per (eta, omega_rpm): RESULT_COLUMNS
    runs: pd.DataFrame  # one row per manifest row: what happened to it
    failed: pd.DataFrame  # video, stage, message
    excluded: pd.DataFrame  # video, eta, omega_rpm, repeat, regime, reason
    conditions: dict = field(default_factory=dict)  # (eta, omega_rpm) -> ConditionResult
    fits: dict = field(default_factory=dict)  # (eta, omega_rpm) -> ProfileFit
    global_fit: object = None  # GlobalKFit, or None when k is imposed
    k: float = float("nan")
    k_source: str = ""
    xi: float = 2.0
    weighted: bool = False
    theta_samples: pd.DataFrame | None = None  # eta, omega_rpm, repeat, theta_deg per frame
    timings: dict = field(default_factory=dict)
    config: dict = field(default_factory=dict)


def _regime_of(res) -> tuple[str, str]:
    reg = getattr(res, "regime", None)
    name = getattr(reg, "regime", None) or (str(reg) if reg is not None else "unknown")
    reason = getattr(reg, "reason", "") or getattr(reg, "message", "") or ""
    return str(name), str(reason)


def fit_points(cond, settings: AnalyzeSettings, *, weighted: bool = False):
    """The points of a condition's combined profile that the model is fitted on.

    As :func:`drumpiv.pipeline.combine.fit_condition` (finite bins with data, ``fit_z_min_h`` <=
    z/H <=
    ``fit_z_max_h``), and with repeats only the bins where *every* repeat has a value: a bin
    filled by one repeat alone has no spread to weigh it with, and the bootstrap over repeats
    needs all of them.

    Returns
    -------
    z_m, vx_m_s : ndarray
    sem_m_s : ndarray or None
        With ``weighted``, the standard errors when every point has a finite, positive one;
        else None (an unweighted fit).
    repeats : list of ndarray or None
        Each repeat's v_x on ``z_m`` (None for a single video).
    """
    prof = cond.profile
    z = np.asarray(prof.z_m, dtype=float)
    vx = np.asarray(prof.vx_m_s, dtype=float)
    keep = np.isfinite(vx) & (np.asarray(prof.n) > 0)
    keep &= (z >= settings.fit_z_min_h * cond.H_fit_m) & (z <= settings.fit_z_max_h * cond.H_fit_m)
    reps = None
    if len(cond.runs) > 1:
        reps = []
        for r in cond.runs:
            rz = np.asarray(r.profile.z_m, dtype=float)
            rv = np.asarray(r.profile.vx_m_s, dtype=float)
            same = rz.size == z.size and np.allclose(rz, z)
            v = rv if same else np.interp(z, rz, rv, left=np.nan, right=np.nan)
            reps.append(v)
            keep &= np.isfinite(v)
        reps = [v[keep] for v in reps]
    sem = np.asarray(prof.vx_sem_m_s, dtype=float)[keep]
    sem = sem if weighted and np.all(np.isfinite(sem) & (sem > 0)) else None
    return z[keep], vx[keep], sem, reps


def fit_one_condition(cond, settings: AnalyzeSettings, *, weighted: bool = False):
    """z_s and lambda of one condition, k and xi fixed (``settings.k``, ``settings.xi``).

    :func:`drumpiv.pipeline.combine.fit_condition` on the points of :func:`fit_points`.
    """
    from drumpiv.model.fit import fit_profile
    from drumpiv.piv.profile import check_profile

    check_profile(cond.profile)
    z, vx, sem, reps = fit_points(cond, settings, weighted=weighted)
    return fit_profile(
        z, vx, theta_rad=math.radians(cond.theta_deg), H_m=cond.H_fit_m, R_m=cond.R_m,
        d_m=settings.grain_diameter_m, omega_rad_s=settings.omega_rad_s, k=settings.k,
        xi=settings.xi, sem_m_s=sem, repeats=reps,
    )


def _cond_label(eta: float, omega_rpm: float) -> str:
    return f"eta={eta:g} omega={omega_rpm:g}rpm"


def aggregate(
    campaign: Campaign,
    records: Sequence[RunRecord],
    *,
    k: float | None = None,
    include_non_rolling: bool = False,
    k_grid=None,
    weighted: bool = False,
) -> BatchResult:
    """Combine repeats per condition, fit k once over all conditions, then z_s and lambda each.

    Parameters
    ----------
    campaign : Campaign
    records : sequence of RunRecord
        From :func:`measure_campaign`.
    k : float, optional
        Impose k instead of fitting it (also ``k`` in the config).
    include_non_rolling : bool
        Keep runs that are not in the rolling regime (otherwise excluded, with the reason).
    k_grid : array_like, optional
        The k values of the residual curve (:func:`drumpiv.model.fit.fit_global_k`'s default
        otherwise).
    weighted : bool
        Weight the residuals by each bin's standard error (the spread between repeats).
        Default: unweighted, as the paper's "sum of all residuals".

    Returns
    -------
    BatchResult

    Notes
    -----
    The paper's procedure (Section IV, "Velocity profile"): xi fixed (2), k found once by
    minimising the sum of the residuals of all fits, then z_s and lambda fitted per experiment
    with that k. The residuals are unweighted by default: with three repeats the spread per bin
    is itself uncertain, and it is smallest deep in the bed (solid body, the same in every
    repeat), so weighted fits let those bins and any PIV bias common to all repeats decide k
    and lambda (on the synthetic campaign of the tests, weighting moved k from 1.24 to 1.46 and
    lambda/H down by 15 %). The parameters' uncertainties come from the Jacobian (scaled by the
    residuals) and the bootstrap over repeats either way.
    """
    from drumpiv.model.fit import ProfileData, fit_global_k
    from drumpiv.pipeline.combine import combine_runs

    t0 = time.perf_counter()
    xi = float(campaign.config.get("xi", 2.0))
    k_fixed = k if k is not None else campaign.k_imposed
    failed, excluded, run_rows = [], [], []
    groups: dict[tuple[float, float], list[int]] = {}
    for rec in records:
        st = campaign.settings[rec.index]
        row = {"video": rec.video, "eta": rec.eta, "omega_rpm": rec.omega_rpm,
               "repeat": rec.repeat, "status": rec.status, "stage": rec.stage,
               "message": rec.message, "regime": "", "theta_deg": np.nan, "H_m": np.nan,
               "n_pairs": np.nan, "seconds": rec.seconds, "cache_key": rec.cache_key}
        if rec.status == "failed":
            failed.append({"video": rec.video, "stage": rec.stage, "message": rec.message})
            run_rows.append(row)
            continue
        res = rec.result
        name, reason = _regime_of(res)
        s = res.surface.loc[res.surface["ok"]]
        row.update(regime=name, theta_deg=float(s["theta_deg"].mean()),
                   H_m=float(s["H_m"].mean()), n_pairs=int(res.n_pairs))
        if name != "rolling" and not (include_non_rolling or st.include_non_rolling):
            why = f"regime {name}" + (f": {reason}" if reason else "")
            excluded.append({"video": rec.video, "eta": rec.eta, "omega_rpm": rec.omega_rpm,
                             "repeat": rec.repeat, "regime": name, "reason": why})
            row["status"] = "excluded"
            row["message"] = why
        else:
            label = rec.omega_rpm if np.isfinite(rec.omega_rpm) else _MEASURED
            groups.setdefault((rec.eta, label), []).append(rec.index)
        run_rows.append(row)

    by_index = {r.index: r for r in records}
    groups = _label_measured(groups, by_index)
    conditions, cond_settings = {}, {}
    for key, idx in sorted(groups.items()):
        st0 = campaign.settings[idx[0]]
        if st0.omega_rad_s is None:  # the speed measured on the repeats, as analyze uses it
            st0 = replace(st0, omega_rad_s=rpm_to_rad_s(key[1]))
        if st0.grain_diameter_m is None:  # estimated on the first repeat
            st0 = replace(st0, grain_diameter_m=_grain_of(by_index[idx[0]].result, st0))
        videos = [by_index[i].video for i in idx]
        try:
            d_set = {_grain_of(by_index[i].result, campaign.settings[i]) for i in idx}
            if len(d_set) > 1:
                raise InputError(f"repeats of {_cond_label(*key)} give different grain diameters "
                                 f"{sorted(d_set)}")
            cond = combine_runs([by_index[i].result for i in idx],
                                replace(st0, include_non_rolling=True))
        except DrumpivError as exc:
            failed.extend({"video": v, "stage": "combine", "message": str(exc)} for v in videos)
            continue
        conditions[key] = cond
        cond_settings[key] = st0

    gfit = None
    if conditions and k_fixed is None:
        from drumpiv.model.fit import validate_profile
        from drumpiv.piv.profile import check_profile

        profiles = []
        for key, cond in list(conditions.items()):
            z, vx, sem, _ = fit_points(cond, cond_settings[key], weighted=weighted)
            pdata = ProfileData(
                z_m=z, vx_m_s=vx, sem_m_s=sem, theta_rad=math.radians(cond.theta_deg),
                H_m=cond.H_fit_m, R_m=cond.R_m, d_m=cond_settings[key].grain_diameter_m,
                omega_rad_s=cond_settings[key].omega_rad_s, label=_cond_label(*key),
            )
            try:  # a condition the model cannot be fitted to must not sink the global k
                check_profile(cond.profile)
                validate_profile(z, vx, sem_m_s=sem, theta_rad=pdata.theta_rad, H_m=pdata.H_m,
                                 R_m=pdata.R_m, d_m=pdata.d_m, omega_rad_s=pdata.omega_rad_s)
            except DrumpivError as exc:
                failed.extend({"video": r.path, "stage": "fit", "message": str(exc)}
                              for r in cond.runs)
                del conditions[key]
                continue
            profiles.append(pdata)
    if conditions and k_fixed is None:
        try:
            gfit = fit_global_k(profiles, xi=xi, k_grid=k_grid)
        except DrumpivError as exc:
            raise InputError(f"the global fit of k failed over {len(profiles)} condition(s): {exc} "
                             "(impose one with --k)") from None
        k_val, k_source = float(gfit.k), "global fit"
    elif k_fixed is not None:
        k_val, k_source = float(k_fixed), "imposed"
    else:
        k_val, k_source = float("nan"), "none (no condition could be fitted)"

    fits = {}
    for key, cond in list(conditions.items()):
        try:
            fits[key] = fit_one_condition(cond, replace(cond_settings[key], k=k_val, xi=xi),
                                          weighted=weighted)
        except DrumpivError as exc:
            failed.extend({"video": r.path, "stage": "fit", "message": str(exc)}
                          for r in cond.runs)
    results = results_table(conditions, fits)
    theta = []
    for rec in records:
        if rec.result is None:
            continue
        s = rec.result.surface
        s = s.loc[s["ok"], "theta_deg"].to_numpy()
        theta.append(pd.DataFrame({"eta": rec.eta, "omega_rpm": rec.omega_rpm,
                                   "repeat": str(rec.repeat), "theta_deg": s}))
    return BatchResult(
        results=results,
        runs=pd.DataFrame(run_rows),
        failed=pd.DataFrame(failed, columns=["video", "stage", "message"]),
        excluded=pd.DataFrame(excluded,
                              columns=["video", "eta", "omega_rpm", "repeat", "regime", "reason"]),
        conditions=conditions, fits=fits, global_fit=gfit, k=k_val, k_source=k_source, xi=xi,
        weighted=weighted,
        theta_samples=pd.concat(theta, ignore_index=True) if theta else None,
        timings={"aggregate_s": time.perf_counter() - t0, "weighted": weighted},
        config=dict(campaign.config),
    )


_MEASURED = "measured"


def _grain_of(result, settings: AnalyzeSettings) -> float:
    """The grain diameter a video was measured with: its own record (an estimate when the
    settings gave none), or the settings' (a result cached before it was recorded)."""
    d = getattr(result, "grain_diameter_m", float("nan"))
    return float(d) if d is not None and np.isfinite(d) else settings.grain_diameter_m


def _label_measured(groups: dict, by_index: dict) -> dict:
    """Conditions whose rows give no ``omega_rpm``, labelled by the speed measured on their
    repeats (their mean, rpm, to 4 significant digits): one speed per eta."""
    from drumpiv.units import rad_s_to_rpm

    out = {}
    for (eta, label), idx in groups.items():
        if label == _MEASURED:
            om = [by_index[i].result.omega_rad_s for i in idx]
            label = float(f"{rad_s_to_rpm(float(np.mean(om))):.4g}")
        out.setdefault((eta, label), []).extend(idx)
    return out


def results_table(conditions: dict, fits: dict) -> pd.DataFrame:
    """One row per fitted (eta, omega_rpm), the design's ``results.csv`` columns first."""
    rows = []
    for key in sorted(fits):
        cond, f = conditions[key], fits[key]
        rows.append({
            "eta": key[0], "omega_rpm": key[1], "n_repeats": len(cond.runs),
            "theta_deg": cond.theta_deg, "theta_std_deg": cond.theta_std_deg, "H_m": cond.H_m,
            "k": f.k, "xi": f.xi, "z_s_m": f.z_s_m, "lambda_m": f.lambda_m, "z0_m": f.z0_m,
            "lambda_over_H": f.lambda_over_H, "z0_over_H": f.z0_over_H, "rmse_m_s": f.rmse_m_s,
            "regime": cond.regime,
            "H_std_m": cond.H_std_m, "H_fit_m": cond.H_fit_m, "R_m": cond.R_m,
            "rotation": cond.rotation,
            "z_s_err_m": getattr(f, "z_s_err_m", np.nan),
            "lambda_err_m": getattr(f, "lambda_err_m", np.nan),
            "z0_over_H_err": getattr(f, "z0_over_H_err", np.nan),
            "lambda_over_H_err": getattr(f, "lambda_over_H_err", np.nan),
            "r2": getattr(f, "r2", np.nan), "fit_quality": getattr(f, "quality", ""),
        })
    cols = list(RESULT_COLUMNS) + ["H_std_m", "R_m", "rotation", "z_s_err_m", "lambda_err_m",
                                   "z0_over_H_err", "lambda_over_H_err", "r2", "fit_quality"]
    return pd.DataFrame(rows, columns=cols)


# --------------------------------------------------------------------------------------------
# Step 4: outputs
# --------------------------------------------------------------------------------------------


def _union_grid(zs: list[np.ndarray]) -> np.ndarray:
    z = np.unique(np.round(np.concatenate(zs), 12)) if zs else np.array([])
    return z


def to_xarray(res: BatchResult):
    """The campaign as one CF-1.10 dataset (``results.nc``).

    Dimensions: ``condition`` (with coordinates ``eta``, ``omega`` in rad s-1 and the
    manifest's ``omega_rpm`` label), ``z`` (the union of the conditions' bin centres; missing
    where a condition has no bin), ``k_grid`` (the residual curve of the global fit of k).
    """
    import xarray as xr

    from drumpiv import cf
    from drumpiv.model.equations import drum_velocity
    from drumpiv.pipeline.outputs import FIT_LONG_NAMES

    D = cf.describe
    keys = sorted(res.fits)
    zs = [np.asarray(res.conditions[k].profile.z_m, dtype=float) for k in keys]
    z = _union_grid(zs)
    n, m = len(keys), len(z)
    vx, sem, nn, model, drum = (np.full((n, m), np.nan) for _ in range(5))
    for i, key in enumerate(keys):
        cond, f = res.conditions[key], res.fits[key]
        p = cond.profile
        zi = np.round(np.asarray(p.z_m, dtype=float), 12)
        j = np.searchsorted(z, zi)
        vx[i, j] = np.asarray(p.vx_m_s)
        sem[i, j] = np.asarray(p.vx_sem_m_s)
        nn[i, j] = np.asarray(p.n)
        inside = z <= cond.H_fit_m
        model[i, inside] = f.predict(z[inside])
        drum[i, inside] = drum_velocity(z[inside], f.omega_rad_s, cond.R_m)
    rpm = np.array([k[1] for k in keys], dtype=float)
    ds = xr.Dataset(coords={
        "condition": ("condition", np.arange(n), D("condition index (eta, Omega)", "1")),
        "eta": ("condition", np.array([k[0] for k in keys], dtype=float),
                D("grain concavity eta", "1")),
        "omega": ("condition", rpm_to_rad_s(rpm), D("drum angular speed Omega", "rad s-1")),
        "omega_rpm": ("condition", rpm, D("drum speed as in the manifest (label)", "rpm")),
        "z": ("z", z, D("height above the drum wall along e_z in Sigma", "m", positive="up",
                        axis="Z")),
    })
    ds["vx"] = (("condition", "z"), vx, D("mean downhill velocity v_x in Sigma", "m s-1"))
    ds["vx_sem"] = (("condition", "z"), sem, D("standard error of the mean v_x", "m s-1"))
    ds["n"] = (("condition", "z"), nn, D("number of valid PIV vectors in the bin", "1"))
    ds["vx_model"] = (("condition", "z"), model, D("fitted model v_x(z)", "m s-1"))
    ds["vx_drum"] = (("condition", "z"), drum,
                     D("solid-body rotation of the drum, -Omega (R - z)", "m s-1"))
    units = {"theta_deg": "degree", "theta_std_deg": "degree", "H_m": "m", "H_std_m": "m",
             "H_fit_m": "m", "R_m": "m", "k": "1", "xi": "1", "z_s_m": "m", "lambda_m": "m",
             "z0_m": "m", "lambda_over_H": "1", "z0_over_H": "1", "rmse_m_s": "m s-1",
             "n_repeats": "1", "z_s_err_m": "m", "lambda_err_m": "m", "z0_over_H_err": "1",
             "lambda_over_H_err": "1", "r2": "1"}
    tab = res.results.set_index(["eta", "omega_rpm"]).loc[keys] if keys else res.results
    for col, u in units.items():
        if col in tab.columns:
            ds[col] = ("condition", tab[col].to_numpy(dtype=float),
                       D(FIT_LONG_NAMES.get(col, col.replace("_", " ")), u))
    for col, ln in (("regime", "flow regime from theta(t)"),
                    ("rotation", "rotation sense as the camera sees it (cw or ccw)"),
                    ("fit_quality", "quality of the fit (ok, or why not)")):
        if col in tab.columns:
            ds[col] = ("condition", tab[col].astype(str).to_numpy(dtype=object), D(ln))
    if res.global_fit is not None:
        g = res.global_fit
        ds = ds.assign_coords(k_grid=("k_grid", np.asarray(g.k_grid, dtype=float),
                                      D("model constant k tried by the global fit", "1")))
        ds["chi2_of_k"] = ("k_grid", np.asarray(g.chi2_curve, dtype=float),
                           D("summed residual (chi2) over all conditions at each k", "1"))
    ds["k_global"] = ((), float(res.k), D(f"model constant k of the campaign ({res.k_source})",
                                          "1"))
    ds["xi_global"] = ((), float(res.xi), D("model constant xi of the campaign", "1"))
    ds.attrs["k_source"] = res.k_source
    cf.finish(ds, title="drumpiv batch: a campaign's surface angles, profiles and fits",
              comment="z from the drum wall along e_z; v_x > 0 downhill; solid body "
                      "v_d(z) = -Omega (R - z); settings in global_fit.json and report.md")
    return ds


def global_fit_dict(res: BatchResult) -> dict:
    """The content of ``global_fit.json``: k, its interval, the residual curve (or 'imposed')."""
    if res.global_fit is not None:
        d = dict(res.global_fit.to_dict())
        d["k_source"] = res.k_source
        d["weighted"] = res.weighted
        return d
    return {"k": res.k, "k_source": res.k_source, "k_ci": None, "xi": res.xi, "curve": None,
            "weighted": res.weighted,
            "profiles": [dict(label=_cond_label(*key), **f.to_dict())
                         for key, f in sorted(res.fits.items())]}


def write_batch_outputs(res: BatchResult, out_dir: str | os.PathLike, *,
                        figures: bool = True) -> dict:
    """Write the batch's files in ``out_dir`` (each atomically). Returns name -> path."""
    from drumpiv.io import write_csv, write_json, write_netcdf

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = {
        "results.csv": write_csv(out / "results.csv", res.results),
        "failed.csv": write_csv(out / "failed.csv", res.failed),
        "excluded.csv": write_csv(out / "excluded.csv", res.excluded),
        "runs.csv": write_csv(out / "runs.csv", res.runs),
        "global_fit.json": write_json(out / "global_fit.json", global_fit_dict(res)),
    }
    if res.fits:
        from drumpiv import cf

        ds = to_xarray(res)
        written["results.nc"] = write_netcdf(ds, out / "results.nc", cf.encoding(ds))
    if figures and res.fits:
        from drumpiv.figures import batch as plots_batch

        written.update(plots_batch.batch_figures(res, out / "figures"))
    from drumpiv.campaign import report as report

    written["report.md"] = report.write_report(res, out, figures=written)
    return written


def run_batch(
    manifest: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    config: str | os.PathLike | dict | None = None,
    executor: Executor | None = None,
    k: float | None = None,
    include_non_rolling: bool = False,
    measure: Callable | None = None,
    progress: Callable[[RunRecord, int, int], None] | None = None,
    figures: bool = True,
    k_grid=None,
    weighted: bool = False,
    setup: str | os.PathLike | None = None,
) -> tuple[BatchResult, dict]:
    """The whole batch: check, measure (cached), aggregate, write.

    Parameters
    ----------
    manifest : path-like
        The campaign manifest (see :func:`read_manifest`).
    out_dir : path-like
        Output folder; the cache lives in ``out_dir/cache``.
    config : path-like or dict, optional
        Batch-level settings (see :func:`read_batch_config`).
    executor : Executor, optional
        Where videos are measured (default: in this process).
    k : float, optional
        Impose k instead of fitting it over the campaign.
    include_non_rolling : bool
        Keep runs not in the rolling regime.
    measure : callable, optional
        Stand-in for :func:`measure_run` (tests).
    progress : callable, optional
        ``progress(record, done, total)`` after each video.
    figures : bool
        Draw the figures.
    k_grid : array_like, optional
        k values of the global fit's residual curve.
    weighted : bool
        Weighted fits (see :func:`aggregate`).
    setup : path-like, optional
        The set-up file (default: the ``drumpiv.toml`` found for the manifest; see
        :func:`load_campaign`).

    Returns
    -------
    (BatchResult, dict)
        The result and the files written (name -> path).

    Raises
    ------
    InputError
        The manifest or config is refused (nothing runs), or no condition could be fitted
        (``failed.csv`` and ``runs.csv`` are still written to say why).
    """
    t0 = time.perf_counter()
    campaign = load_campaign(manifest, config, setup=setup)
    cache = RunCache(Path(out_dir) / "cache")
    records = measure_campaign(campaign, cache, executor=executor, measure=measure,
                               progress=progress)
    t_measure = time.perf_counter() - t0
    res = aggregate(campaign, records, k=k, include_non_rolling=include_non_rolling,
                    k_grid=k_grid, weighted=weighted)
    res.timings.update({
        "measure_s": t_measure,
        "n_measured": sum(r.status == "measured" for r in records),
        "n_cached": sum(r.status == "cached" for r in records),
        "n_failed": sum(r.status == "failed" for r in records),
        "executor": getattr(executor, "name", "serial"),
    })
    written = write_batch_outputs(res, out_dir, figures=figures)
    res.timings["total_s"] = time.perf_counter() - t0
    if not res.fits:
        raise InputError(
            f"no condition could be fitted: {len(res.failed)} failed and {len(res.excluded)} "
            f"excluded run(s); see {Path(out_dir) / 'failed.csv'} and "
            f"{Path(out_dir) / 'excluded.csv'}"
        )
    return res, written


#: Exit code of ``drumpiv batch`` when some runs failed or were excluded but others were fitted
#: (0: all fitted; 1: none fitted, raised as InputError by :func:`run_batch`).
EXIT_PARTIAL = 3


def exit_code(res: BatchResult) -> int:
    """The exit code a campaign's result calls for: 0 all runs fitted, 3 some failed/excluded.

    (1, no condition fitted at all, is an :class:`~drumpiv.errors.InputError` of
    :func:`run_batch`.)
    """
    return EXIT_PARTIAL if (len(res.failed) or len(res.excluded)) else 0


# --------------------------------------------------------------------------------------------
# Dry run
# --------------------------------------------------------------------------------------------


def plan_campaign(
    manifest: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    config: str | os.PathLike | dict | None = None,
    n_workers: int = 1,
    measure: Callable | None = None,
    setup: str | os.PathLike | None = None,
) -> tuple[pd.DataFrame, dict]:
    """What a batch would run and how long it should take; nothing is measured or written.

    Parameters
    ----------
    manifest, out_dir, config
        As :func:`run_batch`.
    n_workers : int
        Workers the run would use (``--jobs`` or the cluster's).
    measure : callable, optional
        The measuring function the run would use (it is part of the cache key).

    Returns
    -------
    plan : pandas.DataFrame
        One row per video: ``video, eta, omega_rpm, repeat, status`` (``cached``, ``to run`` or
        ``unreadable``), ``n_frames, fps, width, height, n_pairs, estimated_s``.
    summary : dict
        ``n_videos, n_cached, n_to_run, n_unreadable, n_pairs, estimated_s, px_pairs_per_s,
        speed_source, n_workers``.

    Notes
    -----
    Per video :data:`VIDEO_OVERHEAD_S` plus pairs x pixels / speed, the speed the median
    pixel-pairs per second of earlier runs recorded in this cache (or
    :data:`DEFAULT_PX_PAIRS_PER_S`); videos spread over the workers. A rough figure: the PIV
    cost grows with the slice, not the whole frame, and each new worker process compiles its
    numba kernels once (a few seconds).
    """
    from drumpiv.camera.video import open_frames
    from drumpiv.pipeline import vectors as piv_import

    measure = measure or measure_run
    campaign = load_campaign(manifest, config, setup=setup)
    out = Path(out_dir) / "cache"
    cache = RunCache(out) if out.exists() else None
    speed, source = (cache.speed() if cache else
                     (DEFAULT_PX_PAIRS_PER_S, "default estimate (no cache yet)"))
    rows = []
    for i, row in enumerate(campaign.table.to_dict("records")):
        st = campaign.settings[i]
        r = {"video": row["video"], "eta": row["eta"], "omega_rpm": row["omega_rpm"],
             "repeat": row["repeat"], "status": "to run", "n_frames": np.nan, "fps": np.nan,
             "width": np.nan, "height": np.nan, "n_pairs": np.nan, "estimated_s": 0.0,
             "message": ""}
        if cache is not None:
            key = cache.key(cache.video_sha256(row["video"]), st, measure,
                            campaign.options[i] if campaign.options else {})
            if (cache.path(key) / "result.pkl").is_file():
                r["status"] = "cached"
        if piv_import.is_vector_source(row["video"]):
            r["message"] = "PIV vector files (imported, no video to measure)"
            rows.append(r)
            continue
        try:
            src = open_frames(row["video"], fps=st.fps, start_s=st.start_s,
                              duration_s=st.duration_s, allow_truncated=st.allow_truncated)
            n = len(src)
            h, w = src.shape
            r.update(n_frames=n, fps=src.fps, width=w, height=h)
            src.close()
            pairs = len(range(0, max(n - st.pair_gap, 0), st.pair_stride))
            r["n_pairs"] = pairs
            if r["status"] == "to run":
                r["estimated_s"] = VIDEO_OVERHEAD_S + pairs * w * h / speed
        except DrumpivError as exc:
            r["status"], r["message"] = "unreadable", str(exc)
        rows.append(r)
    plan = pd.DataFrame(rows)
    todo = plan[plan["status"] == "to run"]
    n_workers = max(1, int(n_workers))
    # Whole videos are the unit of work: the wall time is at least the longest video.
    est = max(todo["estimated_s"].sum() / n_workers,
              todo["estimated_s"].max() if len(todo) else 0.0)
    summary = {
        "n_videos": len(plan), "n_cached": int((plan["status"] == "cached").sum()),
        "n_to_run": len(todo), "n_unreadable": int((plan["status"] == "unreadable").sum()),
        "n_pairs": int(np.nansum(todo["n_pairs"])) if len(todo) else 0,
        "estimated_s": float(est), "px_pairs_per_s": float(speed), "speed_source": source,
        "n_workers": n_workers,
    }
    return plan, summary
