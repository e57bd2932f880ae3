"""The lab-camera stressor suite through the command line (tests/_robustness.py).

Each case makes (once, cached in ``bench/out/robustness/``) a video of
:mod:`drumpiv.synthetic.labcam`
-- a drum drawn apart from drumpiv's own renderers -- with one stressor, runs ``drumpiv
calibrate`` then ``drumpiv analyze`` as a new user would, and holds the result to the design's
bars, or accepts a refusal / a warning that names the stressor's cause. A failing bar with no
such warning is a silent wrong number: the test fails. The cases the analyzer does not yet hold
are listed with their measured cause in ``_robustness.KNOWN_FAILURES`` and run as strict xfails
(a fix turns them into failures until the mark is removed), so the suite stays a record of what
holds, not a gate that is always red.

The fast cases (1 s at 640x360) run in ``make test``; every other case is ``slow``.
"""

from __future__ import annotations

import pytest
from _robustness import (
    CACHE_DIR,
    FAST_CASES,
    KNOWN_FAILURES,
    SLOW_CASES,
    describe,
    run_case,
    score,
)


def _params(cases):
    out = []
    for c in cases:
        reason = KNOWN_FAILURES.get(c.name)
        marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
        out.append(pytest.param(c, id=c.name, marks=marks))
    return out


def _check(case, tmp_path):
    res = run_case(case, tmp_path, cache=CACHE_DIR / case.name)
    s = score(case, res)
    assert s["passed"], f"{case.name}: {describe(s)}\n  " + "\n  ".join(s["commands"])


@pytest.mark.parametrize("case", _params(FAST_CASES))
def test_lab_camera_case(case, tmp_path):
    _check(case, tmp_path)


@pytest.mark.slow
@pytest.mark.timeout(3600)  # the 4K and bad-day videos take minutes to draw on a loaded machine
@pytest.mark.parametrize("case", _params(SLOW_CASES))
def test_lab_camera_case_slow(case, tmp_path):
    _check(case, tmp_path)
