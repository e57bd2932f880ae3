"""The fast surface detector gives what the detector gave before it was made fast.

``tests/_surface_ref.py`` is a frozen copy of ``drumpiv/surface/detect.py`` as it was before the
speed
work of issue #11 (main 94f0029). Every field of :class:`~drumpiv.surface.detect.SurfaceLine` must
come
out the same, on frames of several kinds: the synthetic 720p drum of the analyze benchmark (both
senses, fill below and above half), a 1080p one, and lab-camera stressors (a light ramp, fixed
glare with its automatic mask, a rolled camera, a rim ellipse, a back-lit dark bed). Integers and
flags exactly; floats to 1e-9 relative, as only the order of a floating-point sum may change.
Any other difference is a change of the detector, not a refactoring, and fails here. The edge
level per grain of issue #19 (``edge_fraction``, on by default, a change of the detector on
purpose) gives the chord's slope alone: turned off, every field must be what it was; left on
(the default), every field but the slope's own (``theta_rad``, and the bed check made along the
line: ``bed_agreement``, ``ok``) must be what it was, the levels (``H``, ``c``, ``H_sigma``,
``theta_sigma``, the roughness) included. Both paths
of the detector are held to it: the compiled column scans and fits (numba) and the numpy one
(``drumpiv.surface.detect.USE_NUMBA = False``).
"""

import math
from dataclasses import fields, replace

import _surface_ref as ref
import numpy as np
import pytest

import drumpiv.surface.detect
from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.surface.detect import SurfaceLine, detect_surface
from drumpiv.surface.glare import static_glare
from drumpiv.synthetic.labcam import LabCamera, LabScene, lab_truth, stressor_scene
from drumpiv.synthetic.synth import SynthParams, iter_synth_frames

REL = 1e-9


@pytest.fixture(params=[True, False], ids=["numba", "numpy"], autouse=True)
def path(request, monkeypatch):
    """Every test on both paths of the detector."""
    monkeypatch.setattr(drumpiv.surface.detect, "USE_NUMBA", request.param)
    return request.param


def synth_case(n_frames: int, **params):
    """``n_frames`` frames of ``iter_synth_frames``, its exact drum and d."""
    p = SynthParams(n_frames=n_frames, **params)
    frames = [f for f, _ in iter_synth_frames(p, grains=True)]
    return frames, DrumFrame(p.center, p.radius_px, 1.0 / p.px_per_m), p.d_m, None


def lab_case(stressor: str, strength: int, rotation: str, n_frames: int, mask: bool = False):
    """``n_frames`` frames of a :mod:`drumpiv.synthetic.labcam` stressor (640x360, as the fast
    cases of
    ``tests/_robustness.py``), the drum its truth says, and the automatic glare mask if asked."""
    base = LabScene(width_px=640, height_px=360, fps=60.0, duration_s=0.5, rotation=rotation)
    sc = stressor_scene(base, stressor, strength)
    cam = LabCamera(sc)
    tr = lab_truth(sc, cam)
    frames = [np.asarray(cam.frame(i / sc.fps, i)) for i in range(n_frames)]
    frames = [f if f.ndim == 2 else f.mean(axis=2).astype(np.uint8) for f in frames]
    el = tr["rim_ellipse"]
    drum = DrumFrame(tuple(tr["center_px"]), tr["radius_px"], tr["m_per_px"],
                     roll_deg=tr["roll_deg"], axis_ratio=el["axis_ratio"],
                     ellipse_angle_deg=el["angle_deg"])
    excl = static_glare(frames, drum, tr["d_px"]) if mask else None
    if mask:
        assert excl is not None and excl.any()  # the case is about the mask
    return frames, drum, tr["d_m"], excl


CASES = {
    "synth-720p-ccw": lambda: synth_case(40, seed=4, jpeg_quality=85),
    "synth-720p-cw-0.8": lambda: synth_case(40, seed=5, rotation="cw", h_over_r=0.8),
    "synth-720p-1.3": lambda: synth_case(10, seed=7, h_over_r=1.3, theta_deg=38.0),
    "synth-1080p": lambda: synth_case(30, seed=6, width_px=1920, height_px=1080),
    "lab-light_gradient": lambda: lab_case("light_gradient", 2, "cw", 8),
    "lab-glare-mask": lambda: lab_case("glare", 2, "ccw", 8, mask=True),
    "lab-roll": lambda: lab_case("roll", 1, "ccw", 6),
    "lab-ellipse": lambda: lab_case("ellipse", 2, "cw", 6),
    "lab-backlit": lambda: lab_case("backlit", 1, "ccw", 6),
}


#: Fields the detector gained after the reference was frozen: what it measures beside the line
#: (the line itself, every field the reference has, must not change).
NEW_FIELDS = ("above_px",)


def assert_same(new: SurfaceLine, old, where: str) -> None:
    for f in fields(SurfaceLine):
        if f.name in NEW_FIELDS:
            continue
        a, b = getattr(new, f.name), getattr(old, f.name)
        if isinstance(b, float):
            same = (math.isnan(a) and math.isnan(b)) or a == b or abs(a - b) <= REL * abs(b)
        else:
            same = type(a) is type(b) and a == b
        assert same, f"{where}: {f.name} {a!r} != {b!r} (before)"


@pytest.mark.parametrize("name", list(CASES))
def test_same_as_before(name):
    frames, drum, d_m, excl = CASES[name]()
    n_ok = 0
    for i, frame in enumerate(frames):
        old = ref.detect_surface(frame, drum, grain_diameter_m=d_m, mask=excl)
        new = detect_surface(frame, drum, grain_diameter_m=d_m, mask=excl, edge_fraction=None)
        assert_same(new, old, f"{name} frame {i}")
        n_ok += old.ok
    assert n_ok >= len(frames) // 2  # the frames hold a surface: the comparison means something


#: Fields that follow the chord's slope, which the edge level per grain (issue #19) sets.
SLOPE_FIELDS = ("theta_rad", "bed_agreement", "ok")


@pytest.mark.parametrize("name", list(CASES))
def test_same_levels_as_before_with_the_edges(name):
    """The default detector (each grain's edge for the slope) keeps every level of before, and
    the rise's sense. Its slope is another measure, of its own per-frame noise (synthetic
    720p and 1080p drums: up to 0.58 deg from before's on a frame, sd about the truth 0.69 ->
    0.71, 0.77 -> 0.81, 0.57 -> 0.64 deg over 40 frames): the mean over the frames, what the
    analysis reports, stays within the bench's bar (0.3 deg) of before's; the slope against
    the truth is test_surface's."""
    frames, drum, d_m, excl = CASES[name]()
    old_th, new_th = [], []
    for i, frame in enumerate(frames):
        old = ref.detect_surface(frame, drum, grain_diameter_m=d_m, mask=excl)
        new = detect_surface(frame, drum, grain_diameter_m=d_m, mask=excl)
        assert_same(replace(new, **{f: getattr(old, f) for f in SLOPE_FIELDS}), old,
                    f"{name} frame {i}")
        if old.ok and new.ok:
            old_th.append(math.degrees(old.theta_rad))
            new_th.append(new.theta_deg)
    assert len(new_th) >= len(frames) // 2  # the frames hold a surface for both
    assert abs(np.mean(new_th) - np.mean(old_th)) <= 0.3


def test_same_as_before_options():
    """The options the analyzer leaves at their defaults, on a few frames: no envelope, no upper
    refit, a forced bed sense, a user mask on a plain synthetic frame, the default grain size,
    and a uint16 and a float frame."""
    frames, drum, d_m, _ = synth_case(3, seed=11, rotation="cw")
    h, w = frames[0].shape
    user = np.zeros((h, w), bool)
    user[300:380, 700:800] = True  # a label on the glass, across the surface
    variants = [
        dict(grain_diameter_m=d_m, envelope_quantile=None),
        dict(grain_diameter_m=d_m, upper_fraction=1.0),
        dict(grain_diameter_m=d_m, bed="bright"),
        dict(grain_diameter_m=d_m, bed="dark"),
        dict(grain_diameter_m=d_m, mask=user),
        dict(),
        dict(grain_diameter_m=d_m, work_px=200, chord_fraction=0.6, sigma_window_d=2.0),
    ]
    for i, frame in enumerate(frames):
        for kw in variants:
            for img in (frame, frame.astype(np.uint16) * 257, frame.astype(np.float64)):
                old = ref.detect_surface(img, drum, **kw)
                new = detect_surface(img, drum, edge_fraction=None, **kw)
                assert_same(new, old, f"frame {i} {img.dtype} {kw.keys()}")


def test_same_as_before_rolled_synth():
    """A rolled, slightly tilted camera on the synthetic drum (the drum frame is not the
    image's)."""
    frames, drum, d_m, _ = synth_case(4, seed=12)
    for roll, q in ((2.0, 1.0), (-1.5, 0.97)):
        d = replace(drum, roll_deg=roll, axis_ratio=q, ellipse_angle_deg=20.0)
        for i, frame in enumerate(frames):
            old = ref.detect_surface(frame, d, grain_diameter_m=d_m)
            new = detect_surface(frame, d, grain_diameter_m=d_m, edge_fraction=None)
            assert_same(new, old, f"roll {roll} q {q} frame {i}")


@pytest.mark.parametrize(("shape", "radius", "grain_px", "work_px"), [
    ((720, 1280), 316.8, 27.2, 120),  # 2 halvings (the analyze benchmark's 720p)
    ((1080, 1920), 475.2, 40.7, 120),  # 3
    ((2160, 3840), 1000.0, 70.0, 60),  # 4: the last on bytes
    ((2160, 3840), 1000.0, 140.0, 40),  # 5: on floats
])
def test_excluded_grid_same_as_before(shape, radius, grain_px, work_px):
    """The mask on the working grid (its block-wise "any", then grown), on sparse and dense
    random masks: a lone excluded pixel must exclude its working pixel, whatever the halvings."""
    from drumpiv.surface.detect import _excluded_work, _plan

    rng = np.random.default_rng(3)
    drum = DrumFrame((shape[1] / 2 - 0.3, shape[0] / 2 + 0.2), radius, 1e-4)
    plan = _plan(drum, shape, work_px, grain_px, 0.02)
    plan_ref = ref._plan(drum, shape, work_px, grain_px, 0.02)
    for p in (1e-6, 1e-4, 0.02):
        m = rng.random(shape) < p
        assert (_excluded_work(m, plan, shape) == ref._excluded_work(m, plan_ref, shape)).all()
