"""ALMA thermal noise from the radiometer equation, as in CASA's simulator (``tsys-atm``).

Per visibility, per real or imaginary part, per polarisation, per channel
(Thompson, Moran & Swenson 2017, eq. 6.50; CASA ``AtmosCorruptor``)::

    sigma = sqrt(2) k T_sys / (eta_a eta_q A sqrt(dnu t_int)),   A = pi D^2 / 4, D = 12 m

    T_sys: R = n(T_cmb) + exp(tau0 X) [n(T_ebb(X)) + n(T_rx)],  T_sys = (h nu/k) / ln(1 + 1/R)

with n(T) = 1/(exp(h nu/kT) - 1), X = 1/sin(elevation), tau0 and T_ebb from ATM
(:mod:`.atmosphere`; T_ebb includes the ground spillover). This is CASA's
``AtmosCorruptor::tsys`` in occupation numbers; the Rayleigh-Jeans form
``T_sys = e^{tau X}[J(T_ebb) + T_rx]`` differs from it by < 0.1 % in bands 6-9.

Image noise: Stokes I = (XX + YY)/2, so each Stokes-I visibility has sigma/sqrt(2) per part;
for weights w_i the dirty-image noise is sqrt(sum w_i^2 sigma_i^2) / sum w_i / sqrt(2), which
for natural weighting of N = N_bl N_int N_chan equal visibilities is sigma / sqrt(2 N).
"""

from __future__ import annotations

import numpy as np

from .. import constants as const
from . import atmosphere as atm

__all__ = [
    "DISH_DIAMETER_M",
    "ETA_Q",
    "SURFACE_RMS_UM",
    "BAND_LOWER_EDGE_GHZ",
    "TRX_CASA67",
    "TRX_CASA4",
    "ALMA_BANDS_GHZ",
    "casa_band",
    "alma_band",
    "check_in_band",
    "TAU_MAX",
    "check_named_band",
    "receiver_temperature",
    "ruze_efficiency",
    "antenna_efficiency",
    "system_temperature",
    "sigma_visibility",
    "natural_image_rms",
    "weighted_image_rms",
]

DISH_DIAMETER_M = 12.0
ETA_Q = 0.845  # correlator efficiency incl. quantisation (CASA simutil)
SURFACE_RMS_UM = 25.0  # Ruze surface rms [um] (CASA simutil for ALMA 12 m)
ETA_BLOCKAGE = 1.0 - (0.75 / 12.0) ** 2  # subreflector blockage, 0.99609
ETA_TAPER = 0.72  # illumination taper efficiency
ETA_SPILL = atm.ETA_SPILL

# Receiver temperatures by band, band chosen by its lower edge (CASA simutil.noisetemp)
BAND_LOWER_EDGE_GHZ = (35.0, 50.0, 84.0, 116.0, 162.0, 211.0, 275.0, 373.0, 500.0, 720.0)
TRX_CASA67 = (28.0, 30.0, 40.0, 42.0, 50.0, 50.0, 72.0, 135.0, 105.0, 230.0)  # CASA 6.7 [K]
TRX_CASA4 = (17.0, 30.0, 45.0, 51.0, 65.0, 55.0, 75.0, 196.0, 100.0, 230.0)  # CASA 4.x, thesis era [K]

# Official ALMA receiver band ranges [GHz], used only to validate a user-named band.
ALMA_BANDS_GHZ = {
    1: (35.0, 50.0), 2: (67.0, 116.0), 3: (84.0, 116.0), 4: (125.0, 163.0), 5: (163.0, 211.0),
    6: (211.0, 275.0), 7: (275.0, 373.0), 8: (385.0, 500.0), 9: (602.0, 720.0), 10: (787.0, 950.0),
}


# Largest slant opacity tau0 X accepted (transmission e^-20 = 2e-9): beyond it T_sys ~ e^{tau X} 270 K
# overflows to ~1e46 K inside the 552/752 GHz water lines, i.e. a sky that no receiver sees through.
# The bands' windows stay far below it (220 GHz: tau0 = 0.06, 680 GHz: 1.4 at 1.262 mm); in-band water-line
# cores are refused as well (448 GHz: tau0 = 33 at 1.262 mm).
TAU_MAX = 20.0


def alma_band(freq_ghz: float):
    """The ALMA band (ALMA_BANDS_GHZ) holding ``freq_ghz`` (the higher one where bands 2 and 3
    overlap), or None between bands and outside 35-950 GHz."""
    f = float(freq_ghz)
    inside = [b for b, (lo, hi) in ALMA_BANDS_GHZ.items() if lo <= f <= hi]
    return max(inside) if inside else None


def check_in_band(freq_ghz: float, where: str = "freq_ghz",
                  hint: str = "give a receiver temperature trx in K to observe anyway") -> int:
    """The ALMA band of ``freq_ghz``; ValueError naming the neighbouring bands where it falls
    between receivers (no CASA receiver temperature exists there)."""
    f = float(freq_ghz)
    if not np.isfinite(f):
        raise ValueError(f"{where} must be finite, got {freq_ghz!r}")
    band = alma_band(f)
    if band is not None:
        return band
    below = [b for b, (lo, hi) in ALMA_BANDS_GHZ.items() if hi < f]
    above = [b for b, (lo, hi) in ALMA_BANDS_GHZ.items() if lo > f]
    if not below or not above:
        raise ValueError(f"{where} = {f:g} GHz is outside the ALMA frequency range 35-950 GHz")
    b0, b1 = max(below), min(above)
    raise ValueError(f"{where} = {f:g} GHz falls between ALMA band {b0} ({ALMA_BANDS_GHZ[b0][0]:g}-"
                     f"{ALMA_BANDS_GHZ[b0][1]:g} GHz) and band {b1} ({ALMA_BANDS_GHZ[b1][0]:g}-"
                     f"{ALMA_BANDS_GHZ[b1][1]:g} GHz): no ALMA receiver there ({hint})")


def casa_band(freq_ghz: float) -> int:
    """CASA's band number for a frequency: the highest band whose lower edge is <= nu."""
    f = float(freq_ghz)
    if f < BAND_LOWER_EDGE_GHZ[0] or f > 950.0:
        raise ValueError(f"freq_ghz = {f:g} is outside the ALMA frequency range 35-950 GHz")
    return int(np.searchsorted(BAND_LOWER_EDGE_GHZ, f, side="right"))


def check_named_band(band: int, freq_ghz: float) -> None:
    """Raise ValueError if ``freq_ghz`` is outside the named ALMA band."""
    if band not in ALMA_BANDS_GHZ:
        raise ValueError(f"band must be one of {sorted(ALMA_BANDS_GHZ)}, got {band!r}")
    lo, hi = ALMA_BANDS_GHZ[band]
    if not lo <= float(freq_ghz) <= hi:
        raise ValueError(f"freq_ghz = {freq_ghz:g} is outside ALMA band {band} ({lo:g}-{hi:g} GHz)")


def receiver_temperature(freq_ghz: float, trx="casa6.7") -> float:
    """Receiver temperature [K]: 'casa6.7' (default), 'casa4' (thesis era) or a number in K.
    The tables hold ALMA's receivers: a frequency between bands (check_in_band) needs a number."""
    if isinstance(trx, str):
        key = trx.lower().replace(" ", "")
        if key in ("casa6.7", "casa6", "casa67", "current"):
            table = TRX_CASA67
        elif key in ("casa4", "casa4.x", "thesis"):
            table = TRX_CASA4
        else:
            raise ValueError(f"trx must be 'casa6.7', 'casa4' or a temperature in K, got {trx!r}")
        check_in_band(freq_ghz)
        return float(table[casa_band(freq_ghz) - 1])
    val = float(trx)
    if not np.isfinite(val) or val <= 0:
        raise ValueError(f"trx must be positive, got {trx!r}")
    casa_band(freq_ghz)  # 35-950 GHz
    return val


def ruze_efficiency(freq_ghz, surface_rms_um=SURFACE_RMS_UM):
    """Ruze (1966) surface efficiency exp(-(4 pi eps nu / c)^2)."""
    x = 4.0 * np.pi * surface_rms_um * 1e-4 * np.asarray(freq_ghz, float) * 1e9 / const.C_LIGHT
    return np.exp(-(x**2))


def antenna_efficiency(freq_ghz):
    """eta_a = eta_Ruze eta_spill eta_blockage eta_taper (0.6461 at 220 GHz, 0.4100 at 680 GHz)."""
    return ruze_efficiency(freq_ghz) * ETA_SPILL * ETA_BLOCKAGE * ETA_TAPER


def system_temperature(freq_ghz, pwv_mm, elevation_deg, trx="casa6.7"):
    """T_sys [K] referred to the top of the atmosphere (CASA AtmosCorruptor::tsys)."""
    el = np.asarray(elevation_deg, float)
    if np.any(el <= 0) or np.any(el > 90):
        raise ValueError(f"elevation must lie in (0, 90] deg, got min {np.min(el):g}")
    airmass = 1.0 / np.sin(np.radians(el))
    tau = atm.zenith_opacity(freq_ghz, pwv_mm) * airmass
    if np.any(tau > TAU_MAX):
        raise ValueError(f"freq_ghz = {np.max(freq_ghz):g} GHz: the atmosphere is opaque (slant opacity "
                         f"{np.max(tau):.3g} > {TAU_MAX:g} at PWV {np.max(pwv_mm):g} mm); choose a frequency in "
                         "an ALMA band or a lower pwv_mm")
    t_ebb = atm.tebb_with_spillover(freq_ghz, pwv_mm, airmass)
    t_rx = receiver_temperature(freq_ghz, trx)
    occ = atm.planck_occupation
    r = occ(atm.T_CMB, freq_ghz) + np.exp(tau) * (occ(t_ebb, freq_ghz) + occ(t_rx, freq_ghz))
    return atm.brightness_temperature(r, freq_ghz)


def sigma_visibility(freq_ghz, pwv_mm, elevation_deg, integration_s, bandwidth_ghz, trx="casa6.7"):
    """Per-visibility noise [Jy] per real/imag part per polarisation (radiometer equation)."""
    if np.any(np.asarray(integration_s) <= 0):
        raise ValueError(f"integration time must be positive, got {integration_s}")
    if np.any(np.asarray(bandwidth_ghz) <= 0):
        raise ValueError(f"bandwidth must be positive, got {bandwidth_ghz}")
    tsys = system_temperature(freq_ghz, pwv_mm, elevation_deg, trx)
    area = np.pi * (DISH_DIAMETER_M * 100.0) ** 2 / 4.0  # cm^2
    sefd = 2.0 * const.K_B * tsys / (antenna_efficiency(freq_ghz) * area)  # erg/s/cm^2/Hz
    sigma = sefd / (ETA_Q * np.sqrt(2.0 * np.asarray(bandwidth_ghz) * 1e9 * np.asarray(integration_s)))
    return sigma / const.JY


def natural_image_rms(sigma_vis_jy, n_baselines, n_integrations, n_channels=1):
    """Natural-weighted Stokes-I image noise sigma / sqrt(2 N_bl N_int N_chan) [Jy/beam]."""
    return sigma_vis_jy / np.sqrt(2.0 * n_baselines * n_integrations * n_channels)


def weighted_image_rms(weights, sigma_vis_jy):
    """Stokes-I image noise for imaging weights w_i: sqrt(sum w^2 sigma^2 / 2) / sum w [Jy/beam]."""
    w = np.asarray(weights, float)
    s = np.broadcast_to(np.asarray(sigma_vis_jy, float), w.shape)
    return float(np.sqrt(np.sum(w**2 * s**2) / 2.0) / np.sum(w))
