"""Atmospheric zenith opacity and sky brightness at the ALMA site (CASA's ATM model, tabulated).

The table ``sgdisc/data/atmosphere/alma_atm.npz`` was made once by
``experiments/make_atm_table.py`` with ``casatools.atmosphere`` (ATM, Pardo et al. 2001,
IEEE TAP 49, 1683) for the site profile CASA's simulator uses with ``thermalnoise='tsys-atm'``
(5000 m, 270 K, 560 mbar, 20 % humidity, 2 km water scale height, -5.6 K/km, tropical).
It holds, on a 0.5 GHz grid from 84 to 950 GHz (monochromatic values):

- ``tau_dry``, ``tau_wet_per_mm``: zenith opacity tau0 = tau_dry + PWV * tau_wet_per_mm
  (ATM's wet opacity is exactly linear in PWV; the generator checks this);
- ``tebb_sky[f, pwv, airmass]``: equivalent blackbody temperature of the sky (CMB behind the
  atmosphere) for perfect sky coupling.

Interpolation is linear in frequency, PWV and air mass. Numpy only (no jit): these are
scene constants, evaluated once per observation.
"""

from __future__ import annotations

import functools
import os

import numpy as np

from .. import constants as const

__all__ = [
    "T_GROUND",
    "ETA_SPILL",
    "T_CMB",
    "atm_table",
    "zenith_opacity",
    "sky_tebb",
    "planck_occupation",
    "brightness_temperature",
    "tebb_with_spillover",
]

T_GROUND = 270.0  # K, ground temperature seen by the spillover (simobserve t_ground default)
ETA_SPILL = 0.95  # forward spillover efficiency = sky coupling (CASA simutil)
T_CMB = 2.725  # K, CMB temperature in CASA's tsys() (Rtcmb term)

_T_ATM = 260.0  # K, effective emitting temperature of the atmosphere (for the line-wing correction)
_T_REF = 300.0  # K, above every tabulated T_ebb (max ~ 270 K); see sky_tebb
_TABLE = os.path.join(os.path.dirname(os.path.dirname(__file__)), "data", "atmosphere", "alma_atm.npz")


@functools.lru_cache(maxsize=1)
def atm_table() -> dict:
    """Load the tabulated ATM model (cached)."""
    with np.load(_TABLE) as d:
        return {k: np.asarray(d[k]) for k in d.files}


def _check_range(freq_ghz, pwv_mm, airmass=None):
    t = atm_table()
    f = np.asarray(freq_ghz, dtype=float)
    p = np.asarray(pwv_mm, dtype=float)
    if np.any(f < t["freq_ghz"][0]) or np.any(f > t["freq_ghz"][-1]):
        raise ValueError(
            f"freq_ghz must lie in {t['freq_ghz'][0]:g}-{t['freq_ghz'][-1]:g} GHz "
            f"(the ALMA atmosphere table's range), got {f}"
        )
    if np.any(p < t["pwv_mm"][0]) or np.any(p > t["pwv_mm"][-1]):
        raise ValueError(f"pwv_mm must lie in {t['pwv_mm'][0]:g}-{t['pwv_mm'][-1]:g} mm, got {p}")
    if airmass is not None:
        a = np.asarray(airmass, dtype=float)
        if np.any(a < 1.0 - 1e-9) or np.any(a > t["airmass"][-1]):
            raise ValueError(
                f"air mass must lie in 1-{t['airmass'][-1]:g} (elevation >= "
                f"{np.degrees(np.arcsin(1 / t['airmass'][-1])):.1f} deg), got max {np.max(a):g}"
            )


def zenith_opacity(freq_ghz, pwv_mm):
    """Zenith opacity tau0(nu, PWV) = tau_dry(nu) + PWV tau_wet(nu) [ATM via CASA]."""
    _check_range(freq_ghz, pwv_mm)
    t = atm_table()
    f = np.asarray(freq_ghz, dtype=float)
    return np.interp(f, t["freq_fine_ghz"], t["tau_dry_fine"]) + np.asarray(pwv_mm, float) * np.interp(
        f, t["freq_fine_ghz"], t["tau_wet_per_mm_fine"]
    )


def _coarse_opacity(f, p):
    t = atm_table()
    return np.interp(f, t["freq_ghz"], t["tau_dry"]) + p * np.interp(f, t["freq_ghz"], t["tau_wet_per_mm"])


def sky_tebb(freq_ghz, pwv_mm, airmass):
    """ATM sky equivalent blackbody temperature [K] (perfect sky coupling), interpolated trilinearly in
    ln(300 K - T_ebb)."""
    _check_range(freq_ghz, pwv_mm, airmass)
    t = atm_table()
    f, p, a = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (freq_ghz, pwv_mm, airmass)))
    a = np.clip(a, 1.0, None)
    # interpolate g = ln(T_ref - T_ebb): for an isothermal slab T_ebb = T_atm - (T_atm - T_bg)
    # e^{-tau X} with tau linear in PWV, so g is nearly linear in PWV and air mass.
    tab = np.log(_T_REF - t["tebb_sky"].astype(np.float64))

    def idx(grid, x):
        i = np.clip(np.searchsorted(grid, x, side="right") - 1, 0, grid.size - 2)
        w = (x - grid[i]) / (grid[i + 1] - grid[i])
        return i, w

    i_f, w_f = idx(t["freq_ghz"], f)
    i_p, w_p = idx(t["pwv_mm"], p)
    i_a, w_a = idx(t["airmass"], a)
    out = np.zeros(f.shape)
    for df, wf in ((0, 1 - w_f), (1, w_f)):
        for dp, wp in ((0, 1 - w_p), (1, w_p)):
            for da, wa in ((0, 1 - w_a), (1, w_a)):
                out = out + wf * wp * wa * tab[i_f + df, i_p + dp, i_a + da]
    # between the 0.5 GHz nodes, correct for the opacity the linear interpolation misses (line
    # wings), with the isothermal-slab slope d T_ebb / d(tau X) = T_atm - T_ebb, T_atm ~ _T_ATM
    tb = _T_REF - np.exp(out)
    dtau = (zenith_opacity(f, p) - _coarse_opacity(f, p)) * a
    return tb + np.maximum(_T_ATM - tb, 0.0) * -np.expm1(-dtau)


def planck_occupation(temp_k, freq_ghz):
    """Photon occupation number n(T) = 1 / (exp(h nu / k T) - 1)."""
    x = const.H_PLANCK * np.asarray(freq_ghz, float) * 1e9 / (const.K_B * np.asarray(temp_k, float))
    return 1.0 / np.expm1(x)


def brightness_temperature(occupation, freq_ghz):
    """Inverse of :func:`planck_occupation`: T = (h nu / k) / ln(1 + 1/n)."""
    hnu_k = const.H_PLANCK * np.asarray(freq_ghz, float) * 1e9 / const.K_B
    return hnu_k / np.log1p(1.0 / np.asarray(occupation, float))


def tebb_with_spillover(freq_ghz, pwv_mm, airmass, eta_spill=ETA_SPILL, t_ground=T_GROUND):
    """Sky brightness seen by the feed: n = eta_s n_sky + (1 - eta_s) n(T_ground) (ATM getTebbSky)."""
    n_sky = planck_occupation(sky_tebb(freq_ghz, pwv_mm, airmass), freq_ghz)
    n = eta_spill * n_sky + (1.0 - eta_spill) * planck_occupation(t_ground, freq_ghz)
    return brightness_temperature(n, freq_ghz)
