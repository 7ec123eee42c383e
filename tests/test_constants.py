"""Every constant in sgdisc.constants against astropy (CODATA 2022 / IAU 2015)."""

import astropy.constants as ac
import astropy.units as u
import pytest

from sgdisc import constants as c


@pytest.mark.parametrize(
    "ours, theirs",
    [
        (c.G, ac.G.cgs.value),
        (c.C_LIGHT, ac.c.cgs.value),
        (c.H_PLANCK, ac.h.cgs.value),
        (c.K_B, ac.k_B.cgs.value),
        (c.SIGMA_SB, ac.sigma_sb.cgs.value),
        (c.M_P, ac.m_p.cgs.value),
        (c.M_U, ac.u.cgs.value),
        (c.AU, u.au.to(u.cm)),
        (c.PC, u.pc.to(u.cm)),
        (c.M_SUN, ac.M_sun.cgs.value),
        (c.R_SUN, ac.R_sun.cgs.value),
        (c.L_SUN, ac.L_sun.cgs.value),
        (c.YEAR, u.yr.to(u.s)),
        (c.JY, u.Jy.to(u.erg / u.s / u.cm**2 / u.Hz)),
        (c.ARCSEC, u.arcsec.to(u.rad)),
    ],
)
def test_constant_matches_astropy(ours, theirs):
    assert ours == pytest.approx(theirs, rel=1e-9)


def test_mu_from_mass_fractions():
    assert 1.0 / (c.X_HYDROGEN / 2 + c.Y_HELIUM / 4) == pytest.approx(c.MU_MOLECULAR, rel=1e-3)
