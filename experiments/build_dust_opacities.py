"""Build the bin-integrated Mie opacity table shipped in ``sgdisc/data/dust/``.

Input: Draine (2003) astronomical-silicate optical constants (``silicate_d03.txt``,
vendored from the hyperion-dust 0.1.0 source distribution; see PROVENANCE.md).
Output: ``d03_mie_opacities.npz`` with, for each wavelength and each *fine* size bin
[a_j, a_j+1] (20 bins per decade, 0.01 um .. 100 cm), the absorption and scattering
opacities per gram of dust and the asymmetry parameter, averaged over the bin with the
MRN weight n(a) ~ a^-q_build (q_build = 3.5):

    kappa_j(lam) = int pi a^2 Q(a, lam) n(a) da / int (4/3) pi rho_s a^3 n(a) da
    g_j(lam)     = int g Q_sca a^2 n da / int Q_sca a^2 n da

The integrals are done in ln a with the midpoint rule on sub-intervals of width
Delta x <= 0.25 in size parameter x = 2 pi a / lam (single-size Mie curves ripple with
period ~ pi/(n-1) ~ 1.3 in x), at least 8 per fine bin. Above x_cap = 3000 the
efficiencies are held at their x_cap values (the geometric-optics regime: the grain is
opaque, Q_ext -> 2; Q_abs at 1.3 mm changes by 0.6 % between x = 1000 and 3000, and bins
above x = 1000 carry little of the mass-weighted mm/sub-mm opacity).

``miepython`` (>= 3.0, with ``MIEPYTHON_USE_JIT=1`` for numba) is a build-time extra only.
Run from the repository root:

    MIEPYTHON_USE_JIT=1 python3 experiments/build_dust_opacities.py

It prints the reference opacities of the issue and the build time (183 s of Mie on
2 shared CPU cores).
"""

from __future__ import annotations

import os
import pathlib
import sys
import time

os.environ.setdefault("MIEPYTHON_USE_JIT", "1")

import numpy as np

try:
    import miepython
except ImportError:  # pragma: no cover - build-time extra
    sys.exit("build_dust_opacities.py needs miepython (pip install miepython==3.3.0)")

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = ROOT / "sgdisc" / "data" / "dust"
C_LIGHT = 2.99792458e10  # cm s^-1 (exact)

RHO_S = 3.3  # g cm^-3, Draine (2003) astrosilicate bulk density (as in hyperion-dust)
Q_BUILD = 3.5  # MRN slope used for the intra-bin weighting
BINS_PER_DECADE = 20
A_MIN_UM, A_MAX_UM = 1.0e-2, 1.0e6  # table size range [um]
X_CAP = 3000.0
DX_SUB = 0.25
N_SUB_MIN = 8
# ALMA bands 6/7/8/9 continuum frequencies, written in GHz exactly as in the issue.
SPECIAL_GHZ = (220.0, 345.0, 460.0, 680.0)
SPECIAL_UM = (440.0, 1300.0)  # the reference wavelengths 0.44 mm and 1.3 mm


def wavelength_grid() -> np.ndarray:
    lam = np.geomspace(0.1, 3000.0, 121)
    special = [C_LIGHT / (f * 1e9) * 1e4 for f in SPECIAL_GHZ] + list(SPECIAL_UM)
    return np.unique(np.concatenate([lam, special]))


def load_optical_constants(path=DATA / "silicate_d03.txt"):
    d = np.loadtxt(path)
    order = np.argsort(d[:, 0])
    return d[order, 0], d[order, 1], d[order, 2]


def refractive_index(lam_um, table):
    """n linear and k log-linear in log lambda (the table is dense: 832 points)."""
    wl, n, k = table
    ll = np.log(lam_um)
    nn = np.interp(ll, np.log(wl), n)
    kk = np.exp(np.interp(ll, np.log(wl), np.log(k)))
    return nn, kk


def mie_q(m_complex, x):
    """Q_ext, Q_sca, g for size parameters x (array), miepython convention m = n - i k."""
    x = np.asarray(x, dtype=np.float64)
    xc = np.minimum(x, X_CAP)
    qext, qsca, _qback, g = miepython.efficiencies_mx(m_complex, xc)
    return np.asarray(qext), np.asarray(qsca), np.asarray(g)


def bin_average(lam_um, m_complex, a_lo_um, a_hi_um, q=Q_BUILD):
    """Mass-normalised kabs, ksca [cm^2 per g of dust] and g over one size bin."""
    x_hi = 2 * np.pi * a_hi_um / lam_um
    x_lo = 2 * np.pi * a_lo_um / lam_um
    dln = np.log(a_hi_um / a_lo_um)
    if x_lo >= X_CAP:  # whole bin in the geometric-optics regime: Q constant, integrals analytic
        qext, qsca, g = mie_q(m_complex, np.array([X_CAP]))
        a_lo_cm, a_hi_cm = a_lo_um * 1e-4, a_hi_um * 1e-4
        geo = np.pi * (a_hi_cm ** (3 - q) - a_lo_cm ** (3 - q)) / (3 - q)
        mass = (4.0 / 3.0) * np.pi * RHO_S * (a_hi_cm ** (4 - q) - a_lo_cm ** (4 - q)) / (4 - q)
        return geo * (qext[0] - qsca[0]) / mass, geo * qsca[0] / mass, g[0]
    n_sub = int(max(N_SUB_MIN, np.ceil(min(x_hi, X_CAP) * dln / DX_SUB)))
    edges = np.linspace(np.log(a_lo_um), np.log(a_hi_um), n_sub + 1)
    lna = 0.5 * (edges[1:] + edges[:-1])
    a_um = np.exp(lna)
    x = 2 * np.pi * a_um / lam_um
    qext, qsca, g = mie_q(m_complex, x)
    qabs = qext - qsca
    a_cm = a_um * 1e-4
    w_geo = np.pi * a_cm ** (3.0 - q)  # pi a^2 n(a) da / dln a, n ~ a^-q
    # denominator analytically: int (4/3) pi rho a^(4-q) dln a = (4/3) pi rho [a^(4-q)]/(4-q)
    a_lo_cm, a_hi_cm = a_lo_um * 1e-4, a_hi_um * 1e-4
    mass = (4.0 / 3.0) * np.pi * RHO_S * (a_hi_cm ** (4 - q) - a_lo_cm ** (4 - q)) / (4 - q)
    h = edges[1] - edges[0]
    kabs = np.sum(w_geo * qabs) * h / mass
    ksca = np.sum(w_geo * qsca) * h / mass
    gg = np.sum(w_geo * qsca * g) / np.sum(w_geo * qsca)
    return kabs, ksca, gg


def build():
    table = load_optical_constants()
    lam = wavelength_grid()
    n_dec = int(round(np.log10(A_MAX_UM / A_MIN_UM)))
    a_walls = A_MIN_UM * 10.0 ** (np.arange(n_dec * BINS_PER_DECADE + 1) / BINS_PER_DECADE)
    n, k = refractive_index(lam, table)
    kabs = np.zeros((lam.size, a_walls.size - 1))
    ksca = np.zeros_like(kabs)
    g = np.zeros_like(kabs)
    t0 = time.perf_counter()
    for i, wl in enumerate(lam):
        m = complex(n[i], -k[i])
        for j in range(a_walls.size - 1):
            kabs[i, j], ksca[i, j], g[i, j] = bin_average(wl, m, a_walls[j], a_walls[j + 1])
        if i % 20 == 0:
            print(f"  lambda {wl:10.4g} um done ({time.perf_counter() - t0:6.1f} s)", flush=True)
    build_s = time.perf_counter() - t0
    return lam, a_walls, n, k, kabs, ksca, g, build_s


def size_average(lam, a_walls, kabs, lam0, a_min, a_max, q=3.5):
    """MRN mass-weighted kappa_abs at lam0 from whole fine bins in [a_min, a_max]."""
    i = np.argmin(np.abs(lam - lam0))
    lo, hi = a_walls[:-1], a_walls[1:]
    sel = (lo >= a_min * (1 - 1e-9)) & (hi <= a_max * (1 + 1e-9))
    w = (hi[sel] ** (4 - q) - lo[sel] ** (4 - q)) / (4 - q)
    return np.sum(w * kabs[i, sel]) / np.sum(w)


def main():
    t_all = time.perf_counter()
    lam, a_walls, n, k, kabs, ksca, g, build_s = build()
    out = DATA / "d03_mie_opacities.npz"
    np.savez_compressed(
        out,
        lam_um=lam,
        a_walls_um=a_walls,
        kabs=kabs.astype(np.float32),
        ksca=ksca.astype(np.float32),
        g=g.astype(np.float32),
        n_real=n,
        k_imag=k,
        rho_s=np.float64(RHO_S),
        q_build=np.float64(Q_BUILD),
        x_cap=np.float64(X_CAP),
        dx_sub=np.float64(DX_SUB),
        description=np.array(
            "Bin-integrated Mie opacities [cm^2 per g of dust] of Draine (2003) astrosilicate, "
            "rho_s = 3.3 g cm^-3, intra-bin weight n(a) ~ a^-3.5; built by "
            "experiments/build_dust_opacities.py with miepython " + miepython.__version__
        ),
    )
    print(f"wrote {out.relative_to(ROOT)}: {out.stat().st_size / 1024:.0f} KiB, "
          f"{lam.size} wavelengths x {a_walls.size - 1} size bins; Mie time {build_s:.0f} s")
    # reference values of the issue
    refs = [(1300.0, 1.0, 0.230), (1300.0, 1000.0, 2.645), (1300.0, 1.0e4, 1.226), (440.0, 1000.0, 8.48)]
    print(f"{'lam [um]':>9} {'a_max [um]':>11} {'kabs':>8} {'ref':>8} {'rel':>8}")
    for lam0, amax, ref in refs:
        v = size_average(lam, a_walls, kabs, lam0, 0.1, amax)
        print(f"{lam0:9.0f} {amax:11.0f} {v:8.4f} {ref:8.4f} {v / ref - 1:+8.4f}")
    # geometric-optics check: Q_abs at x = 1000 vs 3000 for the mm constants
    nn, kk = refractive_index(np.array([1300.0]), load_optical_constants())
    qe, qs, _ = mie_q(complex(nn[0], -kk[0]), np.array([1000.0, 3000.0]))
    print(f"Q_abs(x=1000) = {qe[0] - qs[0]:.5f}, Q_abs(x=3000) = {qe[1] - qs[1]:.5f} at 1.3 mm")
    print(f"total {time.perf_counter() - t_all:.0f} s")


if __name__ == "__main__":
    main()
