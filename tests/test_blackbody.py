"""The shared Planck function: its limits and its integral (Stefan-Boltzmann)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

from sgdisc import constants as c
from sgdisc.blackbody import dplanck_dT, planck_nu


def test_integral_is_sigma_t4_over_pi():
    t = 35.0
    total, _ = quad(lambda lnnu: np.exp(lnnu) * planck_nu(np.exp(lnnu), t), np.log(1e7), np.log(1e15), limit=200)
    assert total == pytest.approx(c.SIGMA_SB * t**4 / np.pi, rel=1e-7)


def test_rayleigh_jeans_and_wien_limits():
    nu, t = 1e9, 300.0  # h nu / k T = 1.6e-4
    assert planck_nu(nu, t) == pytest.approx(2 * nu**2 * c.K_B * t / c.C_LIGHT**2, rel=1e-3)
    nu = 1e15  # x = 160
    wien = 2 * c.H_PLANCK * nu**3 / c.C_LIGHT**2 * np.exp(-c.H_PLANCK * nu / (c.K_B * t))
    assert planck_nu(nu, t) == pytest.approx(wien, rel=1e-12)
    assert planck_nu(nu, 0.0) == 0.0


def test_derivative_matches_autodiff_and_numpy_jax_agree():
    nu = jnp.asarray(345e9)
    for t in (5.0, 30.0, 300.0):
        auto = jax.grad(lambda tt: planck_nu(nu, tt))(jnp.asarray(t))
        assert float(dplanck_dT(nu, jnp.asarray(t))) == pytest.approx(float(auto), rel=1e-10)
        assert float(planck_nu(345e9, t)) == pytest.approx(float(planck_nu(nu, jnp.asarray(t))), rel=1e-14)
