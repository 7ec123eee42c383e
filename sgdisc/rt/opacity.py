"""Frequency grid, Planck functions and dust opacity tables for the radiative transfer.

Opacities are per gram of dust [cm^2 g^-1], one table (lam_um, kabs, ksca, g) per species, as in
RADMC-3D's ``dustkappa_*.inp``. They are interpolated log-log onto the transport wavelength grid
(power-law extrapolation beyond the table, constant below its shortest wavelength).
All integrals over frequency are discrete sums with trapezoid weights dnu on that grid, so that
emission, absorption and the stellar spectrum are mutually consistent (as in RADMC-3D).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import constants as const
from ..blackbody import planck_nu  # noqa: F401  (re-exported: rt.planck_nu)

# Temperature table for mean opacities and re-emission spectra (log-uniform).
T_TABLE_MIN = 0.3  # K
T_TABLE_MAX = 3.0e4  # K
N_T_TABLE = 1600
N_INV = 8192  # inverse table T(emis), uniform in log emis


def interp_opacity(lam_table, k_table, lam):
    """Log-log interpolation of an opacity table; power law beyond the longest wavelength,
    constant below the shortest; zeros stay zero."""
    order = np.argsort(np.asarray(lam_table, dtype=np.float64))  # tables may run either way
    lt = np.log(np.asarray(lam_table, dtype=np.float64)[order])
    kt = np.asarray(k_table, dtype=np.float64)[order]
    lam = np.asarray(lam, dtype=np.float64)
    if np.all(kt > 0):
        lk = np.log(kt)
        out = np.exp(np.interp(np.log(lam), lt, lk))
        if lt.size > 1:
            slope = (lk[-1] - lk[-2]) / (lt[-1] - lt[-2])
            long = np.log(lam) > lt[-1]
            out[long] = np.exp(lk[-1] + slope * (np.log(lam[long]) - lt[-1]))
        return out
    return np.interp(np.log(lam), lt, kt)


def nu_weights(nu):
    """Trapezoid weights dnu for a (monotonic) frequency grid [Hz]."""
    nu = np.asarray(nu, dtype=np.float64)
    w = np.zeros_like(nu)
    d = np.abs(np.diff(nu))
    w[:-1] += 0.5 * d
    w[1:] += 0.5 * d
    return w


def alias_table(p):
    """Walker/Vose alias tables for discrete distributions p (..., n): (prob, alias).

    Sampling: k = floor(u n), keep k if frac(u n) < prob[k] else alias[k] (exact, two gathers)."""
    p = np.asarray(p, dtype=np.float64)
    shape = p.shape
    p = p.reshape(-1, shape[-1])
    n = shape[-1]
    prob = np.ones_like(p)
    alias = np.tile(np.arange(n), (p.shape[0], 1))
    for row in range(p.shape[0]):
        tot = p[row].sum()
        q = p[row] * n / tot if tot > 0 else np.ones(n)
        small = [i for i in range(n) if q[i] < 1.0]
        large = [i for i in range(n) if q[i] >= 1.0]
        while small and large:
            s_, l_ = small.pop(), large.pop()
            prob[row, s_] = q[s_]
            alias[row, s_] = l_
            q[l_] = q[l_] + q[s_] - 1.0
            (small if q[l_] < 1.0 else large).append(l_)
        for i in small + large:
            prob[row, i] = 1.0
    return prob.reshape(shape), alias.reshape(shape).astype(np.int32)


def pack_alias(prob, alias):
    """Alias tables packed into one float32 per entry, v = alias + p (p < 1, the keep
    probability quantised to float32 at that magnitude, < 1e-5 absolute for up to 512 bins):
    one gather per sample instead of two dependent ones. float32 is enough: the sampled
    probabilities differ from the exact ones by < 1e-5 of a bin (far below MC noise)."""
    alias = np.asarray(alias)
    n = int(alias.shape[-1])
    bits = max(1, int(np.ceil(np.log2(n + 1))))
    if bits > 16:
        raise ValueError("pack_alias: at most 65535 bins")
    p = np.minimum(np.asarray(prob, dtype=np.float64), 1.0 - 2.0 ** -(23 - bits))
    v = alias.astype(np.float32) + p.astype(np.float32)
    bad = np.floor(v) != alias
    v = np.where(bad, np.nextafter(alias.astype(np.float32) + np.float32(1.0), np.float32(0.0)), v)
    assert np.all(np.floor(v) == alias)
    return v.astype(np.float32)


def default_wavelengths() -> np.ndarray:
    """The MC wavelength grid of the RADMC-3D reference: 100 log points 0.1 - 1e4 micron."""
    return np.geomspace(0.1, 1.0e4, 100)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DustTables:
    """Opacities on the transport grid and their temperature tables (jnp, float64).

    kabs, ksca, g: (n_s, n_f); emis: (n_s, n_T) emission per gram 4 pi sum kabs B dnu
    [erg s^-1 g^-1]; kross: (n_s, n_T) Rosseland-mean extinction; kplanck: (n_s, n_T) Planck-mean
    absorption; reemit_cdf: (n_s, n_T, n_f) cumulative kabs dB/dT dnu (Bjorkman & Wood 2001).
    """

    lam_um: jax.Array
    nu: jax.Array
    dnu: jax.Array
    kabs: jax.Array
    ksca: jax.Array
    g: jax.Array
    log_t: jax.Array
    emis: jax.Array
    kplanck: jax.Array
    kross: jax.Array
    reemit_cdf: jax.Array
    reemit_prob: jax.Array  # alias tables of kabs dB/dT dnu, (n_s, n_T, n_f)
    reemit_alias: jax.Array
    reemit_packed: jax.Array  # pack_alias(reemit_prob, reemit_alias), float32 (n_s, n_T, n_f)
    inv_log_t: jax.Array  # (n_s, N_INV): log T on a uniform grid in log emis
    inv_le0: jax.Array  # (n_s,) first log emis of that grid
    inv_dle: jax.Array  # (n_s,) its spacing
    n_species: int = dataclasses.field(metadata=dict(static=True))
    n_freq: int = dataclasses.field(metadata=dict(static=True))


def _as_species_list(opacities):
    if isinstance(opacities, dict):
        opacities = [opacities]
    out = []
    for i, o in enumerate(opacities):
        if "lam_um" not in o or "kabs" not in o:
            raise ValueError(f"opacities[{i}] needs 'lam_um' and 'kabs' (cm^2 per g of dust)")
        lam = np.asarray(o["lam_um"], dtype=np.float64)
        z = np.zeros_like(lam)
        ksca = o.get("ksca")
        g = o.get("g")
        out.append((lam, np.asarray(o["kabs"], dtype=np.float64),
                    z if ksca is None else np.asarray(ksca, dtype=np.float64),
                    z if g is None else np.asarray(g, dtype=np.float64)))
        if np.any(out[-1][1] < 0) or np.any(out[-1][2] < 0):
            raise ValueError(f"opacities[{i}]: kabs and ksca must be >= 0")
    return out


def make_dust_tables(opacities, lam_um=None, scattering_mode: int = 1) -> DustTables:
    """Tabulate opacities (a dict or a list of dicts, one per species) on the wavelength grid.

    scattering_mode: 0 no scattering (ksca ignored), 1 isotropic (g ignored), 2 Henyey-Greenstein.
    """
    lam = default_wavelengths() if lam_um is None else np.asarray(lam_um, dtype=np.float64)
    if lam.ndim != 1 or lam.size < 2 or not np.all(np.diff(lam) > 0):
        raise ValueError("lam_um must be a strictly increasing 1D array of >= 2 wavelengths [micron]")
    if scattering_mode not in (0, 1, 2):
        raise ValueError("scattering_mode must be 0 (none), 1 (isotropic) or 2 (Henyey-Greenstein)")
    nu = const.C_LIGHT / (lam * 1e-4)
    dnu = nu_weights(nu)
    specs = _as_species_list(opacities)
    kabs = np.stack([interp_opacity(l, ka, lam) for l, ka, _, _ in specs])
    ksca = np.stack([interp_opacity(l, ks, lam) for l, _, ks, _ in specs])
    g = np.stack([np.interp(np.log(lam), np.log(np.sort(l)), gg[np.argsort(l)]) for l, _, _, gg in specs])
    if scattering_mode == 0:
        ksca = np.zeros_like(ksca)
    if scattering_mode < 2:
        g = np.zeros_like(g)
    T = np.geomspace(T_TABLE_MIN, T_TABLE_MAX, N_T_TABLE)
    B = planck_nu(nu[None, :], T[:, None])  # (n_T, n_f)
    x = np.minimum(const.H_PLANCK * nu[None, :] / (const.K_B * T[:, None]), 700.0)
    dB = B * x / T[:, None] / (-np.expm1(-x))
    emis = 4 * np.pi * np.einsum("sf,tf,f->st", kabs, B, dnu)
    bsum = np.sum(B * dnu, axis=1)
    kplanck = emis / (4 * np.pi * np.maximum(bsum, 1e-300))[None, :]
    kext_r = kabs + ksca * (1.0 - g)
    dbsum = np.sum(dB * dnu, axis=1)
    kross = dbsum[None, :] / np.maximum(np.einsum("sf,tf,f->st", 1.0 / np.maximum(kext_r, 1e-300), dB, dnu), 1e-300)
    w = kabs[:, None, :] * dB[None, :, :] * dnu[None, None, :]
    cdf = np.cumsum(w, axis=2)
    tot = cdf[:, :, -1:]
    cdf = np.where(tot > 0, cdf / np.where(tot > 0, tot, 1.0), np.linspace(1.0 / lam.size, 1.0, lam.size)[None, None, :])
    cdf[:, :, -1] = 1.0
    prob, alias = alias_table(np.where(tot > 0, w, 1.0))
    log_em = np.log(np.maximum(emis, 1e-300))
    le0 = log_em[:, 0]
    dle = (log_em[:, -1] - le0) / (N_INV - 1)
    inv = np.stack([np.interp(le0[s_] + dle[s_] * np.arange(N_INV), log_em[s_], np.log(T)) for s_ in range(len(specs))])
    return DustTables(
        lam_um=jnp.asarray(lam), nu=jnp.asarray(nu), dnu=jnp.asarray(dnu),
        kabs=jnp.asarray(kabs), ksca=jnp.asarray(ksca), g=jnp.asarray(g),
        log_t=jnp.asarray(np.log(T)), emis=jnp.asarray(emis), kplanck=jnp.asarray(kplanck),
        kross=jnp.asarray(kross), reemit_cdf=jnp.asarray(cdf),
        reemit_prob=jnp.asarray(prob), reemit_alias=jnp.asarray(alias), reemit_packed=jnp.asarray(pack_alias(prob, alias)),
        inv_log_t=jnp.asarray(inv), inv_le0=jnp.asarray(le0), inv_dle=jnp.asarray(dle),
        n_species=len(specs), n_freq=lam.size,
    )


def _emission_table_map(tables: DustTables, x, to_emission: bool):
    """Per species, log-linear interpolation between ln T and ln emis_s on the tables' grid, with
    the power-law extrapolation emis ~ T^(4 + beta) below it (the first interval's slope) and
    clamping above; 0 where x <= 0. to_emission: T -> emis, else emis -> T (exact inverses)."""
    x = np.asarray(x, dtype=np.float64)
    logt = np.asarray(tables.log_t)
    em = np.asarray(tables.emis)
    out = np.zeros_like(x)
    for s in range(x.shape[0]):
        ls = np.log(np.maximum(em[s], 1e-300))
        slope = (ls[1] - ls[0]) / (logt[1] - logt[0])
        xs, ys = (logt, ls) if to_emission else (ls, logt)
        pos = x[s] > 0
        lx = np.log(np.where(pos, x[s], 1.0))
        ly = np.interp(lx, xs, ys)
        ext = (lx - xs[0]) * slope if to_emission else (lx - xs[0]) / slope
        ly = np.where(lx < xs[0], ys[0] + ext, ly)
        out[s] = np.where(pos, np.exp(ly), 0.0)
    return out


def emission_from_temperature(tables: DustTables, temperature):
    """emis_s(T) = 4 pi sum kabs B(T) dnu per gram [erg/s/g] for T (n_s, ...) [K] (numpy): the exact
    inverse of ``temperature_from_emission`` (the same table and extrapolation); 0 where T <= 0."""
    return _emission_table_map(tables, temperature, to_emission=True)


def temperature_from_emission(tables: DustTables, emis_per_gram):
    """Invert emis_s(T) = 4 pi sum kabs B(T) dnu for T (n_s, ...) [K]; 0 where emis <= 0 (numpy)."""
    return _emission_table_map(tables, emis_per_gram, to_emission=False)
