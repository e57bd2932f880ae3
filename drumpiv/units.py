"""The unit conversions people type: the library is SI inside (rad/s); labs speak rpm.

The command line converts at once with these; tables that show rpm beside rad/s use them too.
"""

from __future__ import annotations

import math

__all__ = ["RAD_S_PER_RPM", "rpm_to_rad_s", "rad_s_to_rpm"]

#: One revolution per minute in rad/s.
RAD_S_PER_RPM = 2.0 * math.pi / 60.0


def rpm_to_rad_s(rpm):
    """Drum speed in rpm -> rad/s (scalars or arrays)."""
    return rpm * RAD_S_PER_RPM


def rad_s_to_rpm(omega_rad_s):
    """Drum speed in rad/s -> rpm (scalars or arrays)."""
    return omega_rad_s / RAD_S_PER_RPM
