"""drumpiv: rheology of rotating-drum granular flows from video.

The package follows one direction of flow (see ``docs/`` and the design):
frames -> geometry -> PIV in the slice Sigma -> surface-frame profile -> model fit.
SI units inside the library (m, s, rad, Pa); the CLI converts rpm and degrees at once.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
