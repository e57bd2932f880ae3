"""The fast PIV gives what the PIV gave before it was made fast (issue #24, the per-pair cost).

``tests/_frozen_piv.py`` and ``tests/_frozen_piv_correlation.py`` are frozen copies of
``drumpiv/piv/strip.py`` and ``drumpiv/piv/_correlation.py`` as they were before that work. On
frame pairs of several kinds (shear flows of both senses, a local surface, the user's mask, float
frames, a drum cut by the frame's edge, large grains, three passes, every correlation kind, a
5 x 5 median test, the other peak estimators and deformation, a predictor in place of the first
pass, a 720p-like strip, and the whole-frame ``piv_pair`` with and without a mask), every field
of the last pass must come out the same: window positions, flags and counts exactly,
displacements and signal-to-noise to 1e-9 px. They came out bit-identical in every case (also
with ``NPY_DISABLE_CPU_FEATURES`` cutting numpy to its baseline); the tolerance is for a CPU
where numpy sums the outlier replacement's neighbours in another order, which numpy itself does
not fix (``tests/test_piv_strip.py::_sweep_rounding``). The cases hold windows cut by the mask
and rejected vectors (asserted). Both paths are held to it: the compiled kernels (numba) and
the numpy one (``drumpiv.piv.strip.USE_NUMBA = False``).
"""

from __future__ import annotations

import dataclasses

import _frozen_piv as ref
import cv2
import numpy as np
import pytest

import drumpiv.piv.strip
from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.piv import strip as piv
from drumpiv.piv._shear_pair import shear_profile_px, sheared_drum_pair

ATOL_PX = 1e-9
M_PER_PX = 1e-4
R_PX = 200.0
D_PX = 20.0
DRUM = DrumFrame((240.0, 240.0), R_PX, M_PER_PX)
EXACT = ("x_px", "y_px", "valid", "valid_fraction", "in_bed")
CLOSE = ("u_px", "v_px", "s2n")


@pytest.fixture(params=[True, False], ids=["numba", "numpy"], autouse=True)
def path(request, monkeypatch):
    """Every test on both paths of the validation."""
    monkeypatch.setattr(drumpiv.piv.strip, "USE_NUMBA", request.param)
    return request.param


def _pair(seed, rotation="cw", H_px=0.9 * R_PX, theta_deg=30.0, u_top=6.0):
    theta = np.deg2rad(theta_deg)
    a, b = sheared_drum_pair(
        drum=DRUM, theta_rad=theta, rotation=rotation, H_px=H_px, d_px=D_PX,
        profile=lambda z: shear_profile_px(z, H_px, u_top=u_top), seed=seed,
    )
    kw = dict(
        drum=DRUM, theta_rad=theta, rotation=rotation, c_m=(R_PX - H_px) * M_PER_PX,
        d_m=D_PX * M_PER_PX, dt_s=1.0, slice_width_m=6 * D_PX * M_PER_PX,
    )
    return a, b, kw


def _strip_case(case):
    """``(strip, predictor)`` of one named case."""
    seed = {"cw": 3, "ccw": 4, "fast": 5}.get(case, 6)
    rotation = "ccw" if case == "ccw" else "cw"
    a, b, kw = _pair(seed, rotation, theta_deg=10.0 if case == "cut_by_frame" else 30.0,
                     u_top=11.0 if case == "fast" else 6.0)
    st = piv.PIVSettings()
    if case == "H_sigma":
        kw["H_sigma_m"] = 0.9 * R_PX * M_PER_PX - 7.0 * M_PER_PX
    elif case == "excluded":
        ex = np.zeros(a.shape, bool)
        ex[200:240, 230:280] = True
        kw["excluded"] = ex
    elif case == "float":
        a, b = a.astype(np.float64) * 3.1, b.astype(np.float64) * 3.1
    elif case == "cut_by_frame":
        a, b = a[:420], b[:420]
    elif case == "large_grains":
        a, b = (cv2.resize(x, None, fx=2.0, fy=2.0, interpolation=cv2.INTER_CUBIC) for x in (a, b))
        kw["drum"] = DrumFrame((480.5, 480.5), 2 * R_PX, M_PER_PX / 2)
    elif case == "three_passes":
        st = piv.PIVSettings(passes=3)
    elif case in ("masked", "fft"):
        st = piv.PIVSettings(correlation=case)
    elif case == "same_first_pass":
        st = piv.PIVSettings(first_pass_correlation="same", first_pass_bin=1)
    elif case == "openpiv_replacement":
        st = piv.PIVSettings(replace_kernel_size=2, median_threshold=1.2)
    elif case == "strict":  # many rejected vectors, many replaced in the predictor
        st = piv.PIVSettings(median_threshold=0.8, sig2noise_threshold=1.3)
    elif case == "wide_median":  # a 5 x 5 neighbourhood, other estimators and deformation
        st = piv.PIVSettings(median_size=2, median_threshold=1.5, subpixel_method="parabolic",
                             deformation_method="second image", interpolation="cubic")
    elif case == "centroid_peak":
        st = piv.PIVSettings(subpixel_method="centroid", sig2noise_width=1)
    strip = piv.extract_strip(a, b, settings=st, **kw)
    predictor = None
    if case == "predictor":
        z = np.linspace(0.0, 0.9 * R_PX, 40)
        predictor = piv.SlicePredictor(
            z * M_PER_PX, (shear_profile_px(z, 0.9 * R_PX) + 1.0) * M_PER_PX, 2e-3
        )
    return strip, predictor


def _assert_same(old, new):
    for k in EXACT:
        np.testing.assert_array_equal(getattr(new, k), getattr(old, k), err_msg=k)
    for k in CLOSE:
        np.testing.assert_allclose(getattr(new, k), getattr(old, k), rtol=0, atol=ATOL_PX,
                                   err_msg=k)
    assert new.passes == old.passes


def _multipass_of(mod, strip, predictor):
    """The multipass of ``mod`` (the frozen copy or drumpiv's) as measure_strip runs it."""
    return mod._multipass(
        strip.a.astype(np.float32, copy=False), strip.b.astype(np.float32, copy=False),
        strip.mask, strip.settings, strip.layouts, strip.bound_px, detrend_rows=True,
        first_bin=strip.settings.first_pass_bin or 1,
        initial=None if predictor is None else predictor.grid(strip),
    )


STRIP_CASES = ["cw", "ccw", "fast", "H_sigma", "excluded", "float", "cut_by_frame",
               "large_grains", "three_passes", "masked", "fft", "same_first_pass",
               "openpiv_replacement", "strict", "wide_median", "centroid_peak", "predictor"]


@pytest.mark.parametrize("case", STRIP_CASES)
def test_the_strip_multipass_is_the_frozen_one(case):
    strip, predictor = _strip_case(case)
    old = _multipass_of(ref, strip, predictor)
    new = _multipass_of(piv, strip, predictor)
    _assert_same(old, new)
    cut = old.in_bed & (old.valid_fraction < 1.0)
    assert cut.any()  # windows the mask cuts (masked NCC, centroid positions)
    assert old.n_total > 20
    # the public call: the same vectors in the surface frame
    f_old = ref.measure_strip(strip, predictor)
    f_new = piv.measure_strip(strip, predictor)
    scale = strip.m_per_px / strip.dt_s
    for k in ("x_s_m", "z_m", "valid", "n_rejected", "n_total"):
        np.testing.assert_array_equal(getattr(f_new, k), getattr(f_old, k), err_msg=k)
    for k in ("vx_m_s", "vz_m_s"):
        np.testing.assert_allclose(getattr(f_new, k), getattr(f_old, k), rtol=0,
                                   atol=ATOL_PX * scale, err_msg=k)


def test_the_cases_hold_rejected_vectors_and_replaced_predictors():
    """What the validation and the replacement must get right is there to get wrong."""
    n_rej = {}
    for case in ("cw", "fast", "strict", "openpiv_replacement"):
        strip, predictor = _strip_case(case)
        n_rej[case] = [p["n_rejected"] for p in _multipass_of(ref, strip, predictor).passes]
    assert n_rej["strict"][0] > 3 and n_rej["strict"][-1] > 3, n_rej
    assert sum(sum(v) for v in n_rej.values()) > 15, n_rej


def test_a_720p_strip_is_the_frozen_one():
    """The strip of a 720p drum (R = 330 px, 30 px grains: the benchmark's geometry)."""
    R, D, m = 330.0, 30.0, 0.14 / 330.0
    drum = DrumFrame((640.0, 360.0), R, m)
    H, theta = 0.75 * R, np.deg2rad(30.0)
    a, b = sheared_drum_pair(
        image_shape=(720, 1280), drum=drum, theta_rad=theta, rotation="cw", H_px=H, d_px=D,
        profile=lambda z: shear_profile_px(z, H, u_top=8.0), seed=1,
    )
    strip = piv.extract_strip(
        a, b, drum=drum, theta_rad=theta, rotation="cw", c_m=(R - H) * m, d_m=D * m,
        dt_s=1 / 60, slice_width_m=6 * D * m,
    )
    _assert_same(_multipass_of(ref, strip, None), _multipass_of(piv, strip, None))


@pytest.mark.parametrize("masked", [False, True], ids=["no_mask", "mask"])
def test_piv_pair_is_the_frozen_one(masked):
    """The whole-frame multipass (``piv_pair``), on a grid of many nodes."""
    a, b, _ = _pair(7)
    mask = None
    if masked:
        yy, xx = np.mgrid[: a.shape[0], : a.shape[1]]
        mask = (xx - 240.0) ** 2 + (yy - 240.0) ** 2 <= (R_PX - 2) ** 2
    kw = dict(window_sizes=((64, 64), (32, 32), (16, 16)), overlaps=((32, 32), (16, 16), (8, 8)))
    old = ref.piv_pair(a, b, mask=mask, settings=ref.PIVSettings(**kw))
    new = piv.piv_pair(a, b, mask=mask, settings=piv.PIVSettings(**kw))
    _assert_same(old, new)
    assert old.n_rejected > 0


def test_the_frozen_copy_is_held_to_the_settings_it_knows():
    """The frozen copy and drumpiv take the same settings (a new setting would need a new
    freeze, not a silent default)."""
    names = {f.name for f in dataclasses.fields(piv.PIVSettings)}
    # the strip's pre-filters (drumpiv.piv.prefilter, 2026-12-25) act on the images before
    # the correlation and are off by default, which is what the identity tests run
    prefilters = {"high_pass_d": None, "intensity_cap_std": None, "static_light": False}
    defaults = piv.PIVSettings()
    assert {k: getattr(defaults, k) for k in prefilters} == prefilters
    assert names - set(prefilters) == {f.name for f in dataclasses.fields(ref.PIVSettings)}
