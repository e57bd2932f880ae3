"""The paper's model: equations as pure functions, and the fits.

Takes a profile v_x(z) (or DEM fields phi(z), sigma(z)) and the run's scalars; gives the
model's predictions and the fitted parameters with their uncertainty.

==================  ==================================================================
:mod:`.equations`   the stress, pressure, fluidity and velocity of the paper, one function
                    per equation label (``eq:shear_rate``, ``Eq_tau2``, ``eq:Fphi`` ...)
:mod:`.fit`         z_s and lambda per run, k over a batch, the DEM's phi and velocity fits
==================  ==================================================================
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submodules=["equations", "fit"],
    submod_attrs={
        "equations": [
            "velocity_profile",
            "drum_velocity",
            "shear_rate",
            "shear_stress",
            "pressure",
            "fluidity",
            "packing_fraction",
            "derived_quantities",
        ],
        "fit": [
            "ProfileData",
            "ProfileFit",
            "fit_profile",
            "fit_global_k",
            "fit_packing_fraction",
            "fit_dem_mode",
            "fit_global_k_dem",
            "DemRunData",
        ],
    },
)
