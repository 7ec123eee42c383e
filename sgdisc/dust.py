"""Dust: grain-size bins, MRN weights, Stokes numbers, trapping in spiral arms, opacities.

Grain sizes follow Hall et al. (2016, 2018): ``n_dust`` log-spaced bins from a_min to a_max,
an MRN distribution n(a) da ~ a^-q da (q = 3.5; Mathis, Rumpl & Nordsieck 1977) and
astronomical silicate of bulk density rho_s = 3.3 g cm^-3 (Draine 2003). Everything is in cgs
(grain radii in cm); the public constructor :func:`make_dust_params` also accepts astropy
Quantities (plain numbers are microns there).

Two ways to put dust in the disc (used by :mod:`sgdisc.structure`):

- ``mode="mixed"``: every bin a fixed fraction of the dust, the MRN mass fractions
  f_i = int_bin a^(3-q) da / int a^(3-q) da (Hall et al. 2016).
- ``mode="trapping"``: (Hall 2018 thesis ch. 7) the local dust-to-gas ratio varies with the
  spiral phase, the share of each size follows the radial-drift factor 2/(St + 1/St)
  (peaked at St = 1), see :func:`trapping_fractions`.

Opacities come from a Mie table computed once by ``experiments/build_dust_opacities.py``
(D03 astrosilicate optical constants, bin-integrated over 20 fine bins per decade from
0.01 um to 100 cm). :func:`bin_opacities` turns it into per-species opacities for any bin
walls and slope, as weighted sums that are differentiable in a_max and q.
"""

from __future__ import annotations

import dataclasses
import functools
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from . import constants as const
from .blackbody import dplanck_dT, planck_nu
from .units import to_value

__all__ = [
    "RHO_S_SILICATE", "SIGMA_H2", "DustParams", "make_dust_params", "size_bin_walls",
    "bin_centres", "mrn_mass_fractions", "stokes_number", "mean_free_path", "epstein_valid",
    "drift_weight", "trapping_ratio", "trapping_fractions", "OpacityTable",
    "load_opacity_table", "bin_opacities", "size_averaged_opacity", "planck_mean",
    "rosseland_mean", "planck_bnu",
]

RHO_S_SILICATE = 3.3  # g cm^-3: astrosilicate bulk density (Draine 2003; Weingartner & Draine 2001)
SIGMA_H2 = 2.0e-15  # cm^2: H2 collision cross-section for the gas mean free path (Chapman & Cowling)

DATA_DIR = pathlib.Path(__file__).resolve().parent / "data" / "dust"
OPACITY_TABLE_FILE = DATA_DIR / "d03_mie_opacities.npz"

MODES = ("mixed", "trapping")
DRAG_LAWS = ("epstein", "epstein_stokes")


# ----------------------------------------------------------------------------- parameters
@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["a_min", "a_max", "q", "rho_s", "dust_to_gas", "trap_peak", "trap_trough"],
    meta_fields=["n_dust", "mode", "drag"],
)
@dataclasses.dataclass(frozen=True)
class DustParams:
    """Dust parameters (cgs). ``n_dust``, ``mode`` and ``drag`` are static (they change the program).

    a_min, a_max [cm]: size range; q: MRN slope of n(a) ~ a^-q; rho_s [g cm^-3]: grain bulk
    density; dust_to_gas: global dust-to-gas mass ratio; trap_peak / trap_trough: local
    dust-to-gas ratio at arm peaks / troughs before the global rescaling (trapping mode).
    """

    a_min: float = 0.1e-4
    a_max: float = 2000.0e-4
    q: float = 3.5
    rho_s: float = RHO_S_SILICATE
    dust_to_gas: float = 0.01
    trap_peak: float = 0.02
    trap_trough: float = 0.001
    n_dust: int = 20
    mode: str = "mixed"
    drag: str = "epstein"


def make_dust_params(
    *, n_dust: int = 20, a_min=0.1, a_max=2000.0, q: float = 3.5, rho_s: float = RHO_S_SILICATE,
    dust_to_gas: float = 0.01, mode: str = "mixed", trap_peak: float = 0.02,
    trap_trough: float = 0.001, drag: str = "epstein",
) -> DustParams:
    """Validated :class:`DustParams`. a_min, a_max: Quantities or plain numbers in microns.

    Defaults: 20 bins from 0.1 um to 2 mm, q = 3.5, rho_s = 3.3 g cm^-3, dust-to-gas 0.01
    (Hall et al. 2016). Raises ``ValueError`` naming the offending parameter.
    """
    import astropy.units as u

    if not isinstance(n_dust, (int, np.integer)) or n_dust < 1:
        raise ValueError(f"n_dust must be an integer >= 1 (got {n_dust!r})")
    amin = float(to_value(a_min, u.um, "a_min")) * 1e-4
    amax = float(to_value(a_max, u.um, "a_max")) * 1e-4
    if not (np.isfinite(amin) and amin > 0):
        raise ValueError(f"a_min must be positive (got {amin * 1e4:g} um)")
    if not (np.isfinite(amax) and amax > amin):
        raise ValueError(f"a_max must exceed a_min (got a_max = {amax * 1e4:g} um, a_min = {amin * 1e4:g} um)")
    if not np.isfinite(q):
        raise ValueError("q must be finite")
    for name, val in (("rho_s", rho_s), ("dust_to_gas", dust_to_gas), ("trap_peak", trap_peak),
                      ("trap_trough", trap_trough)):
        if not (np.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be positive (got {val!r})")
    if trap_trough > trap_peak:
        raise ValueError("trap_trough must not exceed trap_peak")
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES} (got {mode!r})")
    if drag not in DRAG_LAWS:
        raise ValueError(f"drag must be one of {DRAG_LAWS} (got {drag!r})")
    return DustParams(a_min=amin, a_max=amax, q=float(q), rho_s=float(rho_s),
                      dust_to_gas=float(dust_to_gas), trap_peak=float(trap_peak),
                      trap_trough=float(trap_trough), n_dust=int(n_dust), mode=mode, drag=drag)


# ------------------------------------------------------------------------------ size bins
def size_bin_walls(a_min, a_max, n_dust: int) -> jax.Array:
    """Log-spaced bin walls a_k = a_min (a_max/a_min)^(k/n_dust), k = 0..n_dust [cm]."""
    k = jnp.arange(n_dust + 1) / n_dust
    return a_min * (a_max / a_min) ** k


def bin_centres(walls) -> jax.Array:
    """Representative grain radius of each bin: geometric mean of its walls [cm]."""
    return jnp.sqrt(walls[1:] * walls[:-1])


def _power_integral(lo, hi, p):
    """int_lo^hi a^(p-1) da = (hi^p - lo^p)/p, continuous through p = 0 (-> ln(hi/lo))."""
    L = jnp.log(hi / lo)
    small = jnp.abs(p * L) < 1e-6
    p_safe = jnp.where(small, 1.0, p)
    big = lo**p * jnp.expm1(p_safe * L) / p_safe
    return jnp.where(small, lo**p * L * (1.0 + 0.5 * p * L), big)


def mrn_mass_fractions(walls, q=3.5) -> jax.Array:
    """Mass fraction of each bin for n(a) ~ a^-q: f_i = int_i a^(3-q) da / int a^(3-q) da (sum = 1)."""
    m = _power_integral(walls[:-1], walls[1:], 4.0 - q)
    return m / jnp.sum(m)


# -------------------------------------------------------------------------- gas-grain drag
def stokes_number(a, rho_gas, cs, omega, rho_s=RHO_S_SILICATE):
    """Epstein Stokes number St = rho_s a Omega / (rho_g c_s) (Hall et al. 2018 thesis Eq. 7.x;
    Birnstiel et al. 2010 use the midplane form pi a rho_s / (2 Sigma_g), the same up to O(1))."""
    return rho_s * a * omega / (rho_gas * cs)


def mean_free_path(rho_gas, mu=const.MU_MOLECULAR):
    """Gas mean free path lambda = mu m_H / (rho_g sigma_H2) [cm]."""
    return mu * const.M_H / (rho_gas * SIGMA_H2)


def epstein_valid(a, mfp):
    """True where the Epstein drag law holds: a <= 9 lambda / 4 (Weidenschilling 1977)."""
    return a <= 2.25 * mfp


def stokes_regime_factor(a, mfp):
    """Multiplier turning the Epstein St into the Stokes-regime one for a > 9 lambda/4:
    t_s(Stokes)/t_s(Epstein) = 4a/(9 lambda) (continuous at a = 9 lambda / 4)."""
    return jnp.maximum(1.0, a / (2.25 * mfp))


def drift_weight(st):
    """Radial-drift / trapping efficiency 2/(St + 1/St) = 2 St/(1 + St^2), maximal (= 1) at St = 1."""
    return 2.0 * st / (1.0 + st * st)


def trapping_ratio(pattern, peak=0.02, trough=0.001):
    """Local dust-to-gas ratio varying sinusoidally with the spiral phase,
    d = (peak + trough)/2 + (peak - trough)/2 cos(m(theta_sp - phi)); ``pattern`` is that cosine."""
    return 0.5 * (peak + trough) + 0.5 * (peak - trough) * pattern


def trapping_fractions(st, ratio):
    """Per-size dust-to-gas ratios F_i (species axis 0) (Hall 2018 thesis ch. 7):
    G_i = ratio / n_dust reweighted by 2/(St_i + 1/St_i), renormalised so sum_i F_i = ratio.
    Where every weight vanishes (no gas: St -> inf) F_i = ratio / n_dust."""
    w = drift_weight(st)
    wsum = jnp.sum(w, axis=0)
    ok = wsum > 0
    frac = jnp.where(ok, w / jnp.where(ok, wsum, 1.0), 1.0 / st.shape[0])
    return ratio * frac


# ------------------------------------------------------------------------------ opacities
@dataclasses.dataclass(frozen=True, eq=False)
class OpacityTable:
    """Bin-integrated Mie opacities per gram of dust on fine size bins (numpy, static).

    lam_um (n_lam,), a_walls (n_fine + 1,) [cm], kabs, ksca [cm^2 g^-1] and g, shape
    (n_lam, n_fine); each fine bin averaged with weight a^-q_build (q_build = 3.5).
    """

    lam_um: np.ndarray
    a_walls: np.ndarray
    kabs: np.ndarray
    ksca: np.ndarray
    g: np.ndarray
    rho_s: float
    q_build: float
    description: str = ""

    @property
    def nu(self) -> np.ndarray:
        return const.C_LIGHT / (self.lam_um * 1e-4)


@functools.lru_cache(maxsize=4)
def load_opacity_table(path=None) -> OpacityTable:
    """Load the shipped D03 astrosilicate Mie table (``sgdisc/data/dust/d03_mie_opacities.npz``)."""
    p = pathlib.Path(path) if path is not None else OPACITY_TABLE_FILE
    if not p.exists():
        raise FileNotFoundError(f"{p.name} missing: run experiments/build_dust_opacities.py")
    with np.load(p) as d:
        return OpacityTable(
            lam_um=np.asarray(d["lam_um"], dtype=np.float64),
            a_walls=np.asarray(d["a_walls_um"], dtype=np.float64) * 1e-4,
            kabs=np.asarray(d["kabs"], dtype=np.float64),
            ksca=np.asarray(d["ksca"], dtype=np.float64),
            g=np.asarray(d["g"], dtype=np.float64),
            rho_s=float(d["rho_s"]),
            q_build=float(d["q_build"]),
            description=str(d["description"]),
        )


def _overlap_mass(table: OpacityTable, lo, hi, q):
    """Mass weight of each fine bin j inside [lo, hi] for n ~ a^-q, shape (..., n_fine)."""
    fl = jnp.asarray(table.a_walls[:-1])
    fh = jnp.asarray(table.a_walls[1:])
    lo = jnp.asarray(lo)[..., None]
    hi = jnp.asarray(hi)[..., None]
    a0 = jnp.clip(lo, fl, fh)
    a1 = jnp.clip(hi, fl, fh)
    # where the overlap is empty a1 == a0 (both a wall) and the integral is exactly 0
    return _power_integral(a0, a1, 4.0 - q)


def bin_opacities(walls, q=3.5, table: OpacityTable | None = None, rho_s=None):
    """Per-species opacities for size bins with the given walls [cm] and slope q.

    kappa_i(lam) = sum_j M_ij kappa_j(lam) / sum_j M_ij, M_ij = int_{bin i cap fine bin j}
    a^(3-q) da (mass in the overlap), g_i weighted by kappa_sca. Returns (kabs, ksca, g), each
    (n_species, n_lam) [cm^2 per g of dust]. ``rho_s`` rescales kappa by table.rho_s/rho_s
    (same optical constants, different porosity-free density). Differentiable in walls and q.
    """
    table = table if table is not None else load_opacity_table()
    walls = jnp.asarray(walls)
    if not isinstance(walls, jax.core.Tracer):  # checked at the boundary, skipped under tracing
        lo, hi = float(walls[0]), float(walls[-1])
        if table.a_walls[0] > lo * (1 + 1e-12) or table.a_walls[-1] < hi * (1 - 1e-12):
            raise ValueError(
                f"grain sizes {lo * 1e4:g}..{hi * 1e4:g} um outside the opacity table range "
                f"{table.a_walls[0] * 1e4:g}..{table.a_walls[-1] * 1e4:g} um")
    return _bin_opacities(walls, q, table, rho_s)


def _bin_opacities(walls, q, table, rho_s=None):
    M = _overlap_mass(table, walls[:-1], walls[1:], q)  # (n_species, n_fine)
    msum = jnp.sum(M, axis=-1, keepdims=True)
    kabs = M @ jnp.asarray(table.kabs.T) / msum
    ksca_num = M @ jnp.asarray(table.ksca.T)
    ksca = ksca_num / msum
    g = (M @ jnp.asarray((table.ksca * table.g).T)) / jnp.where(ksca_num > 0, ksca_num, 1.0)
    if rho_s is not None:
        kabs = kabs * table.rho_s / rho_s
        ksca = ksca * table.rho_s / rho_s
    return kabs, ksca, g


def size_averaged_opacity(a_min, a_max, q=3.5, table: OpacityTable | None = None, rho_s=None):
    """Opacity of the whole distribution n(a) ~ a^-q on [a_min, a_max] [cm]: (kabs, ksca, g), (n_lam,).

    Per gram of dust. Differentiable in a_min, a_max and q (a weighted sum over the fine bins).
    """
    walls = jnp.stack([jnp.asarray(a_min, dtype=jnp.float64), jnp.asarray(a_max, dtype=jnp.float64)])
    kabs, ksca, g = bin_opacities(walls, q, table, rho_s)
    return kabs[0], ksca[0], g[0]


planck_bnu = planck_nu  # B_nu(T) [erg s^-1 cm^-2 Hz^-1 sr^-1] (sgdisc.blackbody)


def _nu_quadrature(lam_um):
    """Trapezoid weights in nu over the table wavelengths (nu = c / lam)."""
    nu = const.C_LIGHT / (jnp.asarray(lam_um) * 1e-4)
    w = jnp.zeros_like(nu)
    d = jnp.abs(jnp.diff(nu))
    w = w.at[:-1].add(0.5 * d).at[1:].add(0.5 * d)
    return nu, w


def planck_mean(lam_um, kappa, T):
    """Planck mean kappa_P(T) = int kappa_nu B_nu dnu / int B_nu dnu over the table range.

    kappa: (..., n_lam); T: scalar or 1D -> result (...) or (..., n_T). Both integrals use the
    same quadrature, so a grey kappa is returned exactly. The table spans 0.1 um - 3 mm: the
    truncated Planck tails are < 1 % for about 5 K < T < 5000 K.
    """
    nu, w = _nu_quadrature(lam_um)
    Ta = jnp.atleast_1d(jnp.asarray(T, dtype=jnp.float64))
    b = planck_bnu(nu[None, :], Ta[:, None]) * w  # (n_T, n_lam)
    out = jnp.asarray(kappa) @ b.T / jnp.sum(b, axis=-1)
    return out if jnp.ndim(T) else out[..., 0]


def rosseland_mean(lam_um, kappa, T):
    """Rosseland mean 1/kappa_R = int (1/kappa_nu) dB_nu/dT dnu / int dB_nu/dT dnu.

    Pass kappa = kabs + ksca (1 - g) for the extinction Rosseland mean. Shapes and range
    caveat as :func:`planck_mean`.
    """
    nu, w = _nu_quadrature(lam_um)
    Ta = jnp.atleast_1d(jnp.asarray(T, dtype=jnp.float64))
    d = dplanck_dT(nu[None, :], Ta[:, None]) * w
    out = jnp.sum(d, axis=-1) / ((1.0 / jnp.asarray(kappa)) @ d.T)
    return out if jnp.ndim(T) else out[..., 0]
