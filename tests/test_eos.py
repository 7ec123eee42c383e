"""H2 + He equation of state: classical limits of the partition-function heat capacities."""

import numpy as np
import pytest

from sgdisc.eos import EquationOfState, h2he_gamma_numpy


def test_monatomic_limit_at_low_temperature():
    # rotation frozen (3:1 ortho:para frozen, so ortho stays in J = 1): gamma -> 5/3
    assert h2he_gamma_numpy(np.array([10.0, 20.0])) == pytest.approx(5 / 3, abs=1e-5)


def test_rigid_rotor_limit():
    # T >> theta_rot, << theta_vib: c_v(H2) = 5/2 k; gamma = 1 + (X/2 + Y/4)/(X/2 * 5/2 + Y/4 * 3/2)
    expect = 1 + (0.35 + 0.07) / (0.35 * 2.5 + 0.07 * 1.5)
    assert h2he_gamma_numpy(np.array([600.0]))[0] == pytest.approx(expect, abs=2e-3)


def test_gamma_between_limits_and_falling():
    t = np.logspace(1, 3, 200)
    g = h2he_gamma_numpy(t)
    assert np.all(np.diff(g) <= 1e-6)
    assert 1.40 < g[-1] < 1.45  # ~1.42 at 1000 K (vibration starting)
    assert g[0] == pytest.approx(5 / 3, abs=1e-4)


def test_jax_table_matches_numpy():
    eos = EquationOfState.h2he()
    t = np.logspace(0, 4, 333)
    g, mu = eos.gamma_mu(np.log(t))
    assert np.asarray(g) == pytest.approx(h2he_gamma_numpy(t), abs=2e-5)
    assert np.asarray(mu) == pytest.approx(2.381, abs=1e-3)


def test_bad_eos():
    with pytest.raises(ValueError):
        EquationOfState("vdw")
