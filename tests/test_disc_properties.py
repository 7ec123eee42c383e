"""Property-based stability sweep of the disc solver (hypothesis), and edge cases where methods fail:
opacity-regime boundaries, T -> T_irr, optically thin and very thick radii."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sgdisc import constants as c
from sgdisc.bell_lin_opacity import log_crossing_temperatures
from sgdisc.disc import (
    STATUS_FRAGMENTING, STATUS_IRRADIATED, STATUS_NAMES, STATUS_NO_ROOT, STATUS_OK, DiscPhysics,
    _ln_mdot_residual, _local_state, solve_disc_cgs,
)

N_R = 12
_solve = {
    name: jax.jit(lambda mdot, mstar, t_irr, r_in, r_out, name=name: solve_disc_cgs(
        mdot, mstar, t_irr, 0.01, r_in, r_out, preset=name, n_radii=N_R))
    for name in ("physical", "hall2016")
}


# F compiled once per preset (eager evaluation dispatched each of its ops ~3000 times per sweep)
_residual = jax.jit(_ln_mdot_residual, static_argnums=2)
_residual_on = jax.jit(lambda xs, theta, phys: jax.vmap(lambda x: _ln_mdot_residual(x, theta, phys))(xs),
                       static_argnums=2)


def _theta(*t):
    return tuple(jnp.asarray(v, dtype=jnp.float64) for v in t)


def _is_root(x, theta, phys, tol_x=1e-9):
    """x is a root of F to 1e-9 in ln T (Sigma to 5e-10): F changes sign within +-tol_x, or |F| is
    at round-off level. (|F| alone is the wrong measure near T_irr, where F ~ ln(T^4 - T_irr^4) is
    so steep that a root exact to machine precision can leave |F| ~ 1e-8.)"""
    f = lambda xx: float(_residual(jnp.asarray(xx, dtype=jnp.float64), _theta(*theta), phys))  # noqa: E731
    return abs(f(x)) < 1e-10 or (f(x - tol_x) <= 0.0 <= f(x + tol_x))


def _dense_residual(theta, phys, x_from, n=4000):
    xs = jnp.linspace(x_from, math.log(1e6), n, dtype=jnp.float64)
    return np.asarray(_residual_on(xs, _theta(*theta), phys))


def _mdot_visc_at_q(omega, t_irr, alpha, phys):
    """Mdot = 3 pi alpha cs^2 Sigma_Q / Omega carried at T = T_irr, Q = Q_target by alpha alone."""
    gamma, mu = phys.eos.gamma_mu(jnp.log(t_irr))
    cs2 = float(gamma) * c.K_B * t_irr / (float(mu) * c.M_H)
    sigma_q = math.sqrt(cs2) * omega / (math.pi * c.G * phys.q_toomre)
    return 3 * math.pi * alpha * cs2 * sigma_q / omega


# derandomize: CI sees the same examples every run (a random draw found the T_irr-floored gap below)
@settings(max_examples=int(__import__('os').environ.get('SGDISC_HYP_N', 60)), deadline=None,
          suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(
    log_mdot=st.floats(-10.0, -4.0),
    log_r_in=st.floats(math.log10(0.1), math.log10(1000.0)),
    log_span=st.floats(0.05, 1.3),
    mstar=st.floats(0.05, 5.0),
    t_irr=st.one_of(st.just(0.0), st.floats(0.0, 300.0)),
    preset=st.sampled_from(["physical", "hall2016"]),
)
def test_solver_never_nan_and_roots_are_largest(log_mdot, log_r_in, log_span, mstar, t_irr, preset):
    r_in = 10**log_r_in
    r_out = min(r_in * 10**log_span, 2000.0)
    if r_out <= r_in:
        r_out = r_in * 1.01
    phys = DiscPhysics.from_name(preset)
    prof = _solve[preset](10**log_mdot * c.MSUN_PER_YR, mstar * c.M_SUN, t_irr, r_in * c.AU, r_out * c.AU)
    leaves = jax.tree_util.tree_leaves(prof)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in leaves)
    status = np.asarray(prof.status)
    assert set(np.unique(status)) <= set(STATUS_NAMES)
    for i in range(N_R):
        theta = (jnp.log(prof.omega[i]), jnp.log(prof.mdot), prof.t_irr, prof.alpha_visc)
        if status[i] in (STATUS_OK, STATUS_FRAGMENTING) and float(prof.temperature[i]) == t_irr:
            # self-gravitating at T_irr: no root above T_irr, and alpha_visc alone would leave Q < Q_target
            lo = math.log(max(t_irr * (1 + 1e-9), 1.0))
            assert np.all(_dense_residual(theta, phys, lo) > 0)
            alpha_i = max(float(prof.alpha_visc), phys.alpha_floor)
            assert float(prof.mdot) > _mdot_visc_at_q(float(prof.omega[i]), t_irr, alpha_i, phys)
            assert float(prof.toomre_q[i]) == phys.q_toomre and float(prof.alpha_grav[i]) > 0
        elif status[i] in (STATUS_OK, STATUS_FRAGMENTING):
            x = jnp.log(prof.temperature[i])
            assert _is_root(float(x), theta, phys)
            assert np.all(_dense_residual(theta, phys, x + 1e-5) > 0), "missed a larger root"
            assert float(prof.temperature[i]) > t_irr
        elif status[i] == STATUS_IRRADIATED:
            # no self-gravitating root above T_irr: F > 0 on the whole range
            lo = math.log(max(t_irr * (1 + 1e-9), 1.0))
            assert np.all(_dense_residual(theta, phys, lo) > 0)
            assert float(prof.toomre_q[i]) > phys.q_toomre * (1 - 1e-9)
        elif status[i] == STATUS_NO_ROOT:
            assert float(prof.sigma[i]) == 0.0


def test_irradiated_branch_keeps_q_above_target_at_extreme_mdot():
    """The draw that found the gap: at Mdot = 1e-5 Msun/yr, 1000-10000 au, T_irr = 180 K the
    irradiated branch (alpha = alpha_visc) would have Q = 0.63 < Q_target; these radii must come out
    self-gravitating at T_irr instead (checked by the property test's branch conditions)."""
    test_solver_never_nan_and_roots_are_largest.hypothesis.inner_test(
        log_mdot=-5.0, log_r_in=3.0, log_span=1.0, mstar=1.0, t_irr=180.0, preset="physical")


@pytest.mark.parametrize("preset", ["physical", "hall2016"])
def test_self_gravitating_at_t_irr(preset):
    """Where alpha_visc at T_irr would give Q < Q_target the disc is Q = 2 at T = T_irr (Kratter &
    Murray-Clay 2011): steady accretion Mdot = 3 pi nu Sigma, nu = alpha cs^2/Omega, fixes
    alpha = Mdot Omega/(3 pi cs^2 Sigma) > alpha_visc, and alpha_grav = alpha - alpha_visc > 0 with the
    Gammie beta = 4/(9 gamma (gamma-1) alpha_grav). It is the T -> T_irr+ limit of the Q = 2 root:
    F < 0 at T_irr exactly (alpha_grav = 0) and F > 0 from T_irr (1 + 1e-9) on, so the root lies within
    1e-9 of T_irr, and Sigma_Q there equals Sigma_Q(T_irr) to the solver's tolerance (5e-10)."""
    phys = DiscPhysics.from_name(preset)
    mdot, t_irr, av = 1e-5 * c.MSUN_PER_YR, 180.0, 0.01
    if preset == "hall2016":
        t_irr = 300.0  # at 180 K its (Sigma-free) beta still puts the root above T_irr (1 + 1e-9) here
    prof = solve_disc_cgs(mdot, c.M_SUN, t_irr, av, 1000 * c.AU, 10000 * c.AU, preset=phys, n_radii=N_R)
    status = np.asarray(prof.status)
    at_t_irr = np.asarray(prof.temperature) == t_irr
    assert at_t_irr.sum() >= 5 and np.all(status[at_t_irr] == STATUS_OK)
    om, cs, sig = (np.asarray(getattr(prof, f))[at_t_irr] for f in ("omega", "cs", "sigma"))
    alpha, ag, beta = (np.asarray(getattr(prof, f))[at_t_irr] for f in ("alpha", "alpha_grav", "beta"))
    gamma, mu = (float(v) for v in phys.eos.gamma_mu(jnp.log(t_irr)))
    assert cs == pytest.approx(math.sqrt(gamma * c.K_B * t_irr / (mu * c.M_H)), rel=1e-12)
    assert cs * om / (math.pi * c.G * sig) == pytest.approx(phys.q_toomre, rel=1e-12)
    assert np.all(np.asarray(prof.toomre_q)[at_t_irr] == phys.q_toomre)
    nu = alpha * cs**2 / om
    assert 3 * math.pi * nu * sig == pytest.approx(mdot, rel=1e-12)
    assert np.all(alpha > av) and ag == pytest.approx(alpha - av, rel=1e-12)
    assert beta == pytest.approx(4 / (9 * gamma * (gamma - 1) * ag), rel=1e-12)
    for i in np.flatnonzero(at_t_irr):
        theta = (jnp.log(prof.omega[i]), jnp.log(prof.mdot), prof.t_irr, prof.alpha_visc)
        assert mdot > _mdot_visc_at_q(float(prof.omega[i]), t_irr, max(av, phys.alpha_floor), phys)  # F(T_irr) < 0
        assert float(_ln_mdot_residual(jnp.log(t_irr * (1 + 1e-9)), theta, phys)) > 0
    # continuous with the radii where the scan still finds the root just above T_irr
    root = np.flatnonzero((status == STATUS_OK) & ~at_t_irr & (np.asarray(prof.temperature) < t_irr * (1 + 1e-6)))
    for i in root:
        assert float(prof.alpha[i]) == pytest.approx(float(alpha[0]), rel=1e-5)


def _solve_at(phys, ln_omega, mdot, t_irr):
    r = (c.G * c.M_SUN / math.exp(2 * ln_omega)) ** (1 / 3)
    return solve_disc_cgs(mdot, c.M_SUN, t_irr, 0.01, r, r * 1.0001, preset=phys, n_radii=2)


@pytest.mark.parametrize("preset", ["physical", "hall2016"])
@pytest.mark.parametrize("boundary", [0, 1, 2, 3])
def test_root_exactly_at_a_regime_boundary(preset, boundary):
    """Impose (0.1 % above) the Mdot a disc would have with T exactly at an opacity join.

    At some joins F touches zero there from above (a tangent root): raising Mdot by 0.1 % turns it
    into two roots ~0.03 in ln T apart straddling the join; the solver must find the upper one."""
    phys = DiscPhysics.from_name(preset)
    ln_omega = math.log(2e-9)
    ln_rho0 = 2 * ln_omega - math.log(2 * math.pi * c.G * 4)
    x_b = float(log_crossing_temperatures(ln_rho0)[boundary])
    mdot = 1.001 * float(jnp.exp(_local_state(jnp.asarray(x_b), ln_omega, 0.0, 0.01, phys)["ln_mdot"]))
    prof = _solve_at(phys, ln_omega, mdot, 0.0)
    assert int(prof.status[0]) in (STATUS_OK, STATUS_FRAGMENTING)
    theta = (jnp.asarray(ln_omega), jnp.log(mdot), jnp.asarray(0.0), jnp.asarray(0.01))
    x = jnp.log(prof.temperature[0])
    assert abs(float(_ln_mdot_residual(x, theta, phys))) < 1e-9
    # F(x_b) < 0 now, so the largest root lies above the join, and no root lies above the solver's
    assert float(x) > x_b
    assert np.all(_dense_residual(theta, phys, x + 1e-6) > 0)


@pytest.mark.parametrize("preset", ["physical", "hall2016"])
def test_temperature_approaching_t_irr(preset):
    """Mdot just above / below the value at T = T_irr: root just above T_irr, then the irradiated branch."""
    phys = DiscPhysics.from_name(preset)
    ln_omega, t_irr = math.log(1e-10), 20.0
    mdot_edge = float(jnp.exp(_local_state(jnp.log(t_irr * (1 + 1e-6)), ln_omega, t_irr, 0.01, phys)["ln_mdot"]))
    above = _solve_at(phys, ln_omega, mdot_edge * 1.01, t_irr)
    below = _solve_at(phys, ln_omega, mdot_edge * 0.99, t_irr)
    assert int(above.status[0]) == STATUS_OK and 20.0 < float(above.temperature[0]) < 21.0
    assert int(below.status[0]) == STATUS_IRRADIATED and float(below.temperature[0]) == pytest.approx(20.0)
    # Sigma is continuous across the switch (Q -> 2 from above)
    assert float(below.sigma[0]) == pytest.approx(float(above.sigma[0]), rel=0.05)


@pytest.mark.parametrize("preset", ["physical", "hall2016"])
def test_optically_thin_and_very_thick(preset):
    phys = DiscPhysics.from_name(preset)
    thin = solve_disc_cgs(1e-8 * c.MSUN_PER_YR, c.M_SUN, 0.0, 0.0, 500 * c.AU, 2000 * c.AU, preset=phys, n_radii=8)
    thick = solve_disc_cgs(1e-4 * c.MSUN_PER_YR, c.M_SUN, 0.0, 0.0, 0.1 * c.AU, 0.5 * c.AU, preset=phys, n_radii=8)
    assert float(jnp.max(thin.tau)) < 0.1 and float(jnp.min(thick.tau)) > 1e3
    for prof in (thin, thick):
        ok = np.isin(np.asarray(prof.status), [STATUS_OK, STATUS_FRAGMENTING])
        assert ok.any()
        for i in np.flatnonzero(ok):
            theta = (jnp.log(prof.omega[i]), jnp.log(prof.mdot), prof.t_irr, prof.alpha_visc)
            assert abs(float(_ln_mdot_residual(jnp.log(prof.temperature[i]), theta, phys))) < 1e-9
