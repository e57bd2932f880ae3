"""The free surface over a video: the per-frame table and the rotation sense.

Takes a frame source and the drum; gives a table ``frame, time_s, theta_deg, H_m, ok, ...``
(:func:`surface_series`, one :func:`~drumpiv.surface.detect.detect_surface` per frame; the
columns and their units in :data:`SERIES_COLUMNS` and :data:`SERIES_UNITS`) and ``"cw"`` or
``"ccw"`` from the tilt of the surface (:func:`rotation_sense`, the majority of the frames).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from drumpiv.camera.drum_frame import DrumFrame, rotation_from_rise
from drumpiv.errors import InputError
from drumpiv.surface.detect import SurfaceLine, detect_surface

if TYPE_CHECKING:  # pandas where a table is made: a worker's rows (series_row) need none
    import pandas as pd

__all__ = [
    "surface_series",
    "rotation_sense",
    "ThetaGate",
    "theta_gate",
]


#: A frame's surface angle this far from the sampled frames' median (degrees) at the least is
#: an outlier; the gate widens with the samples' own spread (:data:`THETA_GATE_IQR` times
#: their interquartile range) so that a slumping drum's saw-tooth passes it.
THETA_GATE_MIN_DEG = 3.0
THETA_GATE_IQR = 3.0


class ThetaGate:
    """The angles a frame's surface may take: the sampled frames' median, give or take.

    A steady flow's angle moves by a degree or less from frame to frame; a frame whose line
    lies several degrees off is one the detector was misled in (glare on the surface, a
    reflection streak taken for bed: the bed check still passes at 0.85 agreement) and a
    person would not draw that line. Such a frame is set aside like one with no surface.
    """

    def __init__(self, theta_ref_deg: float, tol_deg: float, n_samples: int):
        self.theta_ref_deg = float(theta_ref_deg)
        self.tol_deg = float(tol_deg)
        self.n_samples = int(n_samples)

    def admits(self, line: SurfaceLine) -> bool:
        """Whether an ``ok`` line's angle is within the gate (a line not ok is not judged)."""
        return abs(line.theta_deg - self.theta_ref_deg) <= self.tol_deg

    def __repr__(self) -> str:
        return (f"ThetaGate({self.theta_ref_deg:.2f} +- {self.tol_deg:.2f} deg, "
                f"{self.n_samples} samples)")


def theta_gate(lines, *, min_tol_deg: float = THETA_GATE_MIN_DEG,
               iqr_factor: float = THETA_GATE_IQR, min_samples: int = 5) -> ThetaGate | None:
    """The gate of a video's surface angles from the surfaces of its sampled frames.

    Parameters
    ----------
    lines : sequence of SurfaceLine
        The sampled frames' surfaces (those ``ok`` count).
    min_tol_deg, iqr_factor : float
        Half-width: ``max(min_tol_deg, iqr_factor * IQR)`` of the ok angles. The median and
        the interquartile range are not moved by the few misled frames the gate is for.
    min_samples : int
        Fewer ok samples give None (no gate).

    Returns
    -------
    ThetaGate or None
    """
    import numpy as np

    th = np.array([ln.theta_deg for ln in lines if ln.ok], float)
    th = th[np.isfinite(th)]
    if len(th) < min_samples:
        return None
    q25, q50, q75 = np.percentile(th, [25, 50, 75])
    return ThetaGate(q50, max(min_tol_deg, iqr_factor * (q75 - q25)), len(th))

def surface_series(source, drum: DrumFrame, *, frames=None, **detect_kw) -> pd.DataFrame:
    """The surface line of every frame of a source, as a table.

    Parameters
    ----------
    source : drumpiv.camera.video.FrameSource or iterable of ``(index, frame)``
        Frames to analyse; a ``FrameSource`` also gives the times (``time_s``).
    drum : DrumFrame
    frames : range, optional
        Absolute frame indices to analyse (default: the source's selection), e.g. one
        worker's chunk from ``source.chunks(n)``.
    **detect_kw
        Passed to :func:`detect_surface`.

    Returns
    -------
    pandas.DataFrame
        Columns ``frame, time_s, theta_deg, H_m, ok, c_m, rises_to_the_right, n_inliers,
        residual_px, curvature_1_m, theta_sigma_deg, H_sigma_m, roughness_px, above_px``; one
        row per frame; units in ``df.attrs["units"]``.
    """
    if frames is not None:
        it = source.iter_range(frames.start, frames.stop, frames.step)
    else:
        it = iter(source)
    fps = getattr(source, "fps", None)

    def _time(index):  # the container's time where the source has one (variable frame rate)
        if hasattr(source, "time_s"):
            return float(source.time_s(index))
        return index / fps if fps else float("nan")

    rows = [series_row(index, _time(index), detect_surface(frame, drum, **detect_kw))
            for index, frame in it]
    return series_frame(rows)


SERIES_COLUMNS = (
    "frame",
    "time_s",
    "theta_deg",
    "H_m",
    "ok",
    "c_m",
    "rises_to_the_right",
    "n_inliers",
    "residual_px",
    "curvature_1_m",
    "theta_sigma_deg",
    "H_sigma_m",
    "roughness_px",
    "above_px",
)
SERIES_UNITS = {
    "time_s": "s",
    "theta_deg": "deg",
    "H_m": "m",
    "c_m": "m",
    "residual_px": "px",
    "curvature_1_m": "1/m",
    "theta_sigma_deg": "deg",
    "H_sigma_m": "m",
    "roughness_px": "px",
    "above_px": "px",
}


def series_row(index: int, time_s: float, line: SurfaceLine) -> tuple:
    """One row of a surface series (columns :data:`SERIES_COLUMNS`) from a frame's line."""
    return (
        int(index),
        float(time_s),
        line.theta_deg,
        line.H_m,
        bool(line.ok),
        line.c_m,
        bool(line.rises_to_the_right),
        line.n_inliers,
        line.residual_px,
        line.curvature_1_m,
        line.theta_sigma_deg,
        line.H_sigma_m,
        line.roughness_px,
        line.above_px,
    )


def series_frame(rows) -> pd.DataFrame:
    """The surface-series table from rows made by :func:`series_row`, with units in attrs."""
    import pandas as pd

    df = pd.DataFrame(list(rows), columns=list(SERIES_COLUMNS))
    df = df.astype({"frame": "int64", "ok": "bool", "rises_to_the_right": "bool"})
    df.attrs["units"] = dict(SERIES_UNITS)
    return df


def rotation_sense(series: pd.DataFrame, override: str | None = None) -> str:
    """Rotation sense ``"cw"`` or ``"ccw"`` from the surface tilt, by majority of ok frames.

    Parameters
    ----------
    series : DataFrame
        Output of :func:`surface_series` (columns ``ok``, ``rises_to_the_right``).
    override : {"cw", "ccw", "auto", None}
        A forced sense (``--rotation``) is returned as is; ``"auto"``/None reads the tilt.

    Raises
    ------
    InputError
        No ok frame, or as many frames rising to the left as to the right.
    """
    if override not in (None, "auto"):
        if override not in ("cw", "ccw"):
            raise InputError(f"rotation must be cw, ccw or auto, got {override!r}")
        return override
    ok = series[series["ok"]]
    if ok.empty:
        raise InputError("cannot tell the rotation sense: no frame with a free surface found")
    n_right = int(ok["rises_to_the_right"].sum())
    n_left = len(ok) - n_right
    if n_right == n_left:
        raise InputError(
            f"cannot tell the rotation sense: {n_right} frames rise to the right and as many to "
            "the left; give it with --rotation cw|ccw"
        )
    return rotation_from_rise(n_right > n_left)
