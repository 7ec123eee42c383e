"""Synthetic ALMA observations: radiometer noise (CASA tsys-atm), beam mode, interferometer mode
(uv tracks, NUFFT visibilities, weighting, dirty image, Hogbom CLEAN), FITS in/out.

    from sgdisc.observe import Scene, SkyModel, observe
    obs = observe(SkyModel(img_jy_per_pixel, pixel_arcsec=0.005, freq_ghz=220.0),
                  Scene(array="C40-8", time_s=3600, pwv_mm=1.262), key=jax.random.PRNGKey(0))

See docs/observe.md for the model, the conventions and the comparison with CASA.
"""

from .arrays import ALMA_LATITUDE_DEG, AntennaConfig, available_configs, load_config
from .beam import Beam, beam_area_pixels, convolve_beam, correlated_noise, fit_psf, gaussian_kernel
from .clean import hogbom, restore
from .fits import read_image, read_sky_model, write_observation, write_sky_model
from .models import gaussian_source, gaussian_visibility, point_source, powerlaw_disc
from .noise import (antenna_efficiency, natural_image_rms, receiver_temperature, sigma_visibility,
                    system_temperature, weighted_image_rms)
from .scene import PAPER_BANDS, Scene, SkyModel
from .simulate import (Coverage, Observation, choose_mode, coverage, make_beam_observer, make_uv_observer, observe, observe_beam, observe_uv,
                       predict_beam, predict_rms)

__all__ = [
    "ALMA_LATITUDE_DEG", "AntennaConfig", "available_configs", "load_config",
    "Beam", "beam_area_pixels", "convolve_beam", "correlated_noise", "fit_psf", "gaussian_kernel",
    "hogbom", "restore",
    "read_image", "read_sky_model", "write_observation", "write_sky_model",
    "gaussian_source", "gaussian_visibility", "point_source", "powerlaw_disc",
    "antenna_efficiency", "natural_image_rms", "receiver_temperature", "sigma_visibility",
    "system_temperature", "weighted_image_rms",
    "PAPER_BANDS", "Scene", "SkyModel",
    "Coverage", "Observation", "choose_mode", "coverage", "make_beam_observer", "make_uv_observer", "observe", "observe_beam", "observe_uv",
    "predict_beam", "predict_rms",
]
