import math

import numpy as np

from drumpiv.units import rad_s_to_rpm, rpm_to_rad_s


def test_one_revolution_per_second_is_60_rpm():
    assert rpm_to_rad_s(60.0) == 2 * math.pi
    np.testing.assert_allclose(rad_s_to_rpm(rpm_to_rad_s(np.array([1.93, 4.83]))), [1.93, 4.83])
