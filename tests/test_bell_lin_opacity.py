"""Bell & Lin (1994) opacity: the eight laws, their joins, and the low-density T78 < T67 case."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgdisc import bell_lin_opacity as bl


def test_crossings_independent_of_density():
    # T12 = (kappa01/kappa02)^(1/(b2-b1)) = (1e-20)^(-1/9); T23 = (2e17)^(1/7.5)
    assert bl.T12_K == pytest.approx(10 ** (20 / 9), rel=1e-12)
    assert bl.T23_K == pytest.approx((2e17) ** (1 / 7.5), rel=1e-12)


@pytest.mark.parametrize("rho", [1e-14, 1e-11, 1e-9, 1e-6])
@pytest.mark.parametrize(
    "t, regime, k0, a, b",
    [
        (20.0, 1, 2e-4, 0, 2),
        (180.0, 2, 2e16, 0, -7),
        (300.0, 3, 0.1, 0, 0.5),
    ],
)
def test_low_temperature_laws(rho, t, regime, k0, a, b):
    assert int(bl.regime_index(np.log(rho), np.log(t))) == regime
    assert float(bl.opacity(rho, t)) == pytest.approx(k0 * rho**a * t**b, rel=1e-12)


def test_high_temperature_laws_at_high_density():
    rho = 1e-6
    b = np.exp(np.asarray(bl.log_crossing_temperatures(np.log(rho))))
    for regime, t in [(5, np.sqrt(b[3] * b[4])), (6, np.sqrt(b[4] * b[5])), (7, np.sqrt(b[5] * b[6])), (8, 2 * b[6])]:
        i = regime - 1
        expect = bl.KAPPA0[i] * rho ** bl.RHO_EXP[i] * t ** bl.T_EXP[i]
        assert int(bl.regime_index(np.log(rho), np.log(t))) == regime
        assert float(bl.opacity(rho, t)) == pytest.approx(expect, rel=1e-12)


@pytest.mark.parametrize("rho", [1e-18, 1e-14, 1e-10, 1e-8, 1e-4])
def test_continuous_across_every_join(rho):
    ln_rho = np.log(rho)
    for lb in np.asarray(bl.log_crossing_temperatures(ln_rho)):
        below = float(bl.log_opacity(ln_rho, lb - 1e-9))
        above = float(bl.log_opacity(ln_rho, lb + 1e-9))
        assert above == pytest.approx(below, abs=1e-6)


def test_low_density_skips_bound_free_regime():
    rho = 1e-14
    c67 = bl._ln_cross(5, 6, np.log(rho))
    c78 = bl._ln_cross(6, 7, np.log(rho))
    assert c78 < c67  # the fact the issue points out
    b = np.asarray(bl.log_crossing_temperatures(np.log(rho)))
    assert b[5] == pytest.approx(b[6])  # regime 7 has zero width
    t68 = np.exp(bl._ln_cross(5, 7, np.log(rho)))
    # H- law right below T68, electron scattering right above, continuous at T68
    assert float(bl.opacity(rho, 0.999 * t68)) == pytest.approx(1e-36 * rho ** (1 / 3) * (0.999 * t68) ** 10, rel=1e-10)
    assert float(bl.opacity(rho, 1.001 * t68)) == pytest.approx(0.348, rel=1e-12)


def test_smooth_join_close_and_differentiable():
    rho = 1e-10
    t = np.logspace(0.5, 5, 400)
    hard = np.asarray(bl.log_opacity(np.log(rho), np.log(t)))
    smooth = np.asarray(bl.log_opacity(np.log(rho), np.log(t), smooth_width=0.01))
    assert np.max(np.abs(hard - smooth)) < 0.1  # < 10 % in kappa with a 1 % width in T
    d = jax.vmap(jax.grad(lambda x: bl.log_opacity(np.log(rho), x, smooth_width=0.01)))(jnp.log(t))
    assert np.all(np.isfinite(np.asarray(d)))
