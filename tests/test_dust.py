"""Dust stage: size bins, MRN weights, Stokes numbers, trapping weights, Mie opacity table."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgdisc import constants as const
from sgdisc import dust as D

UM = 1e-4  # cm


def test_size_bins_and_mrn_fractions_match_analytic():
    walls = D.size_bin_walls(0.1 * UM, 2000 * UM, 20)
    assert walls.shape == (21,)
    np.testing.assert_allclose(np.asarray(walls)[[0, -1]], [0.1 * UM, 2000 * UM], rtol=1e-14)
    np.testing.assert_allclose(np.diff(np.log(walls)), np.log(2e4) / 20, rtol=1e-12)
    f = D.mrn_mass_fractions(walls, 3.5)
    # n(a) ~ a^-3.5: mass per bin ~ a_hi^0.5 - a_lo^0.5
    ref = np.diff(np.sqrt(np.asarray(walls))) / (np.sqrt(2000 * UM) - np.sqrt(0.1 * UM))
    np.testing.assert_allclose(f, ref, rtol=1e-12)
    assert abs(float(jnp.sum(f)) - 1) < 1e-14


def test_mrn_fractions_continuous_through_q4():
    walls = D.size_bin_walls(0.1 * UM, 1000 * UM, 10)
    f4 = D.mrn_mass_fractions(walls, 4.0)  # equal mass per log bin
    np.testing.assert_allclose(f4, 0.1, rtol=1e-12)
    np.testing.assert_allclose(D.mrn_mass_fractions(walls, 4.0 + 1e-9), f4, rtol=1e-7)


def test_stokes_number_and_drift_weight():
    # St = rho_s a Omega / (rho_g c_s), hand value
    st = D.stokes_number(0.1, 1e-12, 3e4, 2e-8, 3.3)
    assert math.isclose(float(st), 3.3 * 0.1 * 2e-8 / (1e-12 * 3e4), rel_tol=1e-14)
    s = jnp.logspace(-3, 3, 601)
    w = D.drift_weight(s)
    assert float(s[jnp.argmax(w)]) == pytest.approx(1.0, rel=1e-12)
    assert float(jnp.max(w)) == pytest.approx(1.0, rel=1e-14)
    np.testing.assert_allclose(w, 2 / (s + 1 / s), rtol=1e-14)
    # Epstein validity and the Stokes-regime factor, continuous at a = 9 lambda / 4
    mfp = D.mean_free_path(1e-10)
    assert math.isclose(float(mfp), const.MU_MOLECULAR * const.M_H / (1e-10 * D.SIGMA_H2), rel_tol=1e-14)
    assert bool(D.epstein_valid(2.25 * mfp * (1 - 1e-9), mfp)) and not bool(D.epstein_valid(2.3 * mfp, mfp))
    assert float(D.stokes_regime_factor(2.25 * mfp, mfp)) == pytest.approx(1.0)
    assert float(D.stokes_regime_factor(9 * mfp, mfp)) == pytest.approx(4.0)


def test_trapping_fractions_sum_to_local_ratio():
    rng = np.random.default_rng(1)
    st = jnp.asarray(10 ** rng.uniform(-4, 3, size=(20, 7, 5)))
    ratio = jnp.asarray(rng.uniform(0.001, 0.02, size=(7, 5)))
    F = D.trapping_fractions(st, ratio)
    np.testing.assert_allclose(jnp.sum(F, axis=0), ratio, rtol=1e-13)
    # the size with St closest to 1 gets the largest share
    best = np.argmin(np.abs(np.log(np.asarray(st))), axis=0)
    np.testing.assert_array_equal(np.argmax(np.asarray(F), axis=0), best)
    # trapping_ratio spans trough..peak
    assert float(D.trapping_ratio(1.0)) == pytest.approx(0.02)
    assert float(D.trapping_ratio(-1.0)) == pytest.approx(0.001)


@pytest.mark.parametrize("lam, a_max_um, ref", [
    (1300.0, 1.0, 0.230), (1300.0, 1000.0, 2.645), (1300.0, 1.0e4, 1.226), (440.0, 1000.0, 8.48),
])
def test_opacity_reference_values(lam, a_max_um, ref):
    """Issue 3 reference values (D03, rho_s 3.3, q 3.5, a_min 0.1 um, full Mie, bin-integrated), 3 %."""
    table = D.load_opacity_table()
    i = int(np.argmin(np.abs(table.lam_um - lam)))
    assert table.lam_um[i] == pytest.approx(lam, rel=1e-12)  # exact wavelength in the table
    kabs, _, _ = D.size_averaged_opacity(0.1 * UM, a_max_um * UM, 3.5, table)
    assert float(kabs[i]) == pytest.approx(ref, rel=0.03)


def _d03_index(lam_um):
    d = np.loadtxt(D.DATA_DIR / "silicate_d03.txt")
    o = np.argsort(d[:, 0])
    wl, n, k = d[o, 0], d[o, 1], d[o, 2]
    nn = np.interp(np.log(lam_um), np.log(wl), n)
    kk = np.exp(np.interp(np.log(lam_um), np.log(wl), np.log(k)))
    return nn + 1j * kk


def test_rayleigh_limit():
    """Small grains: kappa_abs = 6 pi Im[(eps-1)/(eps+2)]/(lam rho_s), size independent;
    kappa_sca = 2 (2 pi/lam)^4 |K|^2 <a^3>/rho_s; g -> 0 (Bohren & Huffman 1983 §5.2)."""
    table = D.load_opacity_table()
    for lam in (1300.0, 3000.0, 870.0):
        i = int(np.argmin(np.abs(table.lam_um - lam)))
        lam_cm = table.lam_um[i] * UM
        eps = _d03_index(table.lam_um[i]) ** 2
        K = (eps - 1) / (eps + 2)
        kabs, ksca, g = D.size_averaged_opacity(0.01 * UM, 1.0 * UM, 3.5, table)
        ref = 6 * np.pi * K.imag / (lam_cm * table.rho_s)
        assert float(kabs[i]) == pytest.approx(ref, rel=0.01)
        # kappa_sca = int pi a^2 Q_sca n da / int (4/3) pi rho a^3 n da, Q_sca = (8/3) x^4 |K|^2,
        # n ~ a^-3.5 on [a0, a1]: numerator ~ int a^2.5 da, denominator ~ int a^-0.5 da
        a0, a1 = 0.01 * UM, 1.0 * UM
        num = np.pi * (8 / 3) * (2 * np.pi / lam_cm) ** 4 * abs(K) ** 2 * (a1**3.5 - a0**3.5) / 3.5
        den = (4 / 3) * np.pi * table.rho_s * (a1**0.5 - a0**0.5) / 0.5
        assert float(ksca[i]) == pytest.approx(num / den, rel=0.02)
        assert abs(float(g[i])) < 1e-3


def test_opacity_gradient_in_a_max_matches_central_difference():
    table = D.load_opacity_table()
    i = int(np.argmin(np.abs(table.lam_um - 1300.0)))

    def k13(a_max, q):
        return D.size_averaged_opacity(0.1 * UM, a_max, q, table)[0][i]

    for a_max in (0.07, 0.33):  # 0.7 mm, 3.3 mm: inside fine bins (the table is piecewise smooth)
        ga, gq = jax.grad(k13, argnums=(0, 1))(a_max, 3.5)
        h = a_max * 1e-5
        fd = (k13(a_max + h, 3.5) - k13(a_max - h, 3.5)) / (2 * h)
        fdq = (k13(a_max, 3.5 + 1e-5) - k13(a_max, 3.5 - 1e-5)) / 2e-5
        assert np.isfinite(float(ga)) and abs(float(ga)) > 0
        assert float(ga) == pytest.approx(float(fd), rel=1e-6)
        assert float(gq) == pytest.approx(float(fdq), rel=1e-6)


def test_bin_opacities_consistent_with_whole_distribution():
    """Mass-weighted sum of per-bin opacities = opacity of the whole distribution."""
    table = D.load_opacity_table()
    walls = D.size_bin_walls(0.1 * UM, 2000 * UM, 20)
    kb, sb, gb = D.bin_opacities(walls, 3.5, table)
    f = D.mrn_mass_fractions(walls, 3.5)
    ka, sa, ga = D.size_averaged_opacity(0.1 * UM, 2000 * UM, 3.5, table)
    np.testing.assert_allclose(f @ kb, ka, rtol=1e-10)
    np.testing.assert_allclose(f @ sb, sa, rtol=1e-10)
    np.testing.assert_allclose((f @ (sb * gb)) / (f @ sb), ga, rtol=1e-9)
    assert kb.shape == (20, table.lam_um.size)


def test_planck_and_rosseland_means():
    table = D.load_opacity_table()
    lam = table.lam_um
    grey = jnp.full(lam.shape, 3.7)
    assert float(D.planck_mean(lam, grey, 100.0)) == pytest.approx(3.7, rel=1e-13)
    assert float(D.rosseland_mean(lam, grey, 100.0)) == pytest.approx(3.7, rel=1e-13)
    # kappa ~ nu^1: kappa_P = kappa(kT/h) Gamma(5) zeta(5) / (Gamma(4) zeta(4));
    # 1/kappa_R = (1/kappa(kT/h)) Gamma(4) zeta(3) / (Gamma(5) zeta(4))
    zeta3, zeta4, zeta5 = 1.2020569031595942, math.pi**4 / 90, 1.0369277551433699
    T = 50.0
    nu = const.C_LIGHT / (lam * UM)
    nuT = const.K_B * T / const.H_PLANCK
    kap = 2.0 * nu / nuT
    assert float(D.planck_mean(lam, kap, T)) == pytest.approx(2.0 * 24 * zeta5 / (6 * zeta4), rel=5e-3)
    assert float(D.rosseland_mean(lam, kap, T)) == pytest.approx(2.0 / (6 * zeta3 / (24 * zeta4)), rel=5e-3)
    # vectorised over T and species
    kb, _, _ = D.bin_opacities(D.size_bin_walls(0.1 * UM, 1000 * UM, 3), 3.5, table)
    out = D.planck_mean(lam, kb, jnp.array([10.0, 100.0]))
    assert out.shape == (3, 2) and np.all(np.isfinite(out))


def test_bad_dust_input_raises():
    with pytest.raises(ValueError, match="a_max"):
        D.make_dust_params(a_min=10.0, a_max=1.0)
    with pytest.raises(ValueError, match="n_dust"):
        D.make_dust_params(n_dust=0)
    with pytest.raises(ValueError, match="mode"):
        D.make_dust_params(mode="clumpy")
    with pytest.raises(ValueError, match="opacity table"):
        D.bin_opacities(jnp.array([0.001 * UM, 1 * UM]))
    p = D.make_dust_params(a_max=1.0 * __import__("astropy.units").units.cm)
    assert p.a_max == pytest.approx(1.0)


@pytest.mark.slow
def test_table_matches_direct_mie():
    """Regenerate a few fine bins with miepython (build extra) and compare with the shipped table;
    and check the q != 3.5 approximation (build weight a^-3.5 inside fine bins) against a direct
    integration with the true weight: < 0.3 % at 1.3 mm for q = 2.5, 3."""
    pytest.importorskip("miepython")
    import os
    import sys

    os.environ.setdefault("MIEPYTHON_USE_JIT", "1")
    sys.path.insert(0, str(D.DATA_DIR.parents[2] / "experiments"))
    import build_dust_opacities as b

    table = D.load_opacity_table()
    nk = b.load_optical_constants()
    i = int(np.argmin(np.abs(table.lam_um - 1300.0)))
    n, k = b.refractive_index(np.array([1300.0]), nk)
    m = complex(n[0], -k[0])
    aw = table.a_walls * 1e4
    for j in (20, 60, 90, 100, 120):
        kabs, ksca, g = b.bin_average(1300.0, m, aw[j], aw[j + 1])
        assert table.kabs[i, j] == pytest.approx(kabs, rel=1e-6)
        assert table.ksca[i, j] == pytest.approx(ksca, rel=1e-6)
    sel = np.nonzero((aw[1:] <= 1000 * (1 + 1e-9)) & (aw[:-1] >= 0.1 * (1 - 1e-9)))[0]
    for q in (2.5, 3.0):
        ks = np.array([b.bin_average(1300.0, m, aw[j], aw[j + 1], q=q)[0] for j in sel])
        w = (aw[sel + 1] ** (4 - q) - aw[sel] ** (4 - q)) / (4 - q)
        direct = np.sum(w * ks) / np.sum(w)
        tab = float(D.size_averaged_opacity(0.1 * UM, 1000 * UM, q, table)[0][i])
        assert tab == pytest.approx(direct, rel=3e-3)
