"""The speed work on the detection against the still background (issue #19) changes no number.

The helpers that replace a numpy call give that call's value to the bit, and the detections of
one frame that share their work give what each gives alone. (The bench's frames, plain, against
the still background and in bad light, were held to main's code field by field when the work
was done; tests/test_surface_identity.py holds the plain path to the frozen detector.)
"""

import numpy as np

from drumpiv.surface.detect import _np_median_in_place


def test_np_median_in_place_is_numpys_median():
    rng = np.random.default_rng(0)
    for i in range(2000):
        n = int(rng.integers(1, 300))
        a = rng.normal(size=n).astype(np.float32 if i % 2 else np.float64)
        if i % 3 == 0:  # ties
            a = np.round(3 * a).astype(a.dtype)
        if i % 7 == 0:
            a[rng.integers(0, n)] = np.nan
        want, got = np.median(a), _np_median_in_place(a.copy())
        assert got == want or (np.isnan(want) and np.isnan(got)), (i, n, got, want)


def test_shared_detections_are_those_made_alone():
    """The detections of one frame against its still background share the working image, the
    subtraction and the bed's regions (``_shared``): each gives what it gives on its own."""
    from test_surface_background import BAD_LIGHT, _frames

    from drumpiv.surface.background import still_background
    from drumpiv.surface.detect import detect_surface
    from drumpiv.synthetic.labcam import LabScene

    frames, drum, truth = _frames(LabScene(duration_s=3.0, **BAD_LIGHT), n=12)
    kw = {"grain_diameter_m": truth["d_m"]}
    bg = still_background(frames, drum, **kw)
    assert bg is not None
    tries = ({"background": bg, "refine_brightness": False}, {},
             {"background": bg, "refine_brightness": True},
             {"background": bg.span(), "refine_brightness": False, "edge_fraction": None})
    n_ok = 0
    for f in frames:
        shared = {}
        for extra in tries:
            together = detect_surface(f, drum, _shared=shared, **extra, **kw)
            alone = detect_surface(f, drum, **extra, **kw)
            assert _same(together, alone), (extra.keys(), together, alone)
            n_ok += together.ok
    assert n_ok > 0


def _same(a, b):
    da, db = a.to_dict(), b.to_dict()
    return all(x == y or (x != x and y != y) for x, y in zip(da.values(), db.values(),
                                                             strict=True))
