"""The three temperature models behind one interface."""

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgdisc import constants as const
from sgdisc import radmc_io as rio
from sgdisc import rt
from sgdisc.disc import DiscProfile, _PROFILE_FIELDS, _PROFILE_SCALARS
from sgdisc.grid import SphericalGrid

REF = pathlib.Path(__file__).parent / "data" / "radmc3d"


def _profile(T0=300.0, q=0.5, n=64):
    """A hand-built DiscProfile with T = T0 (R / au)^-q from 1 to 100 au (other fields unused)."""
    r = jnp.geomspace(1.0, 100.0, n) * const.AU
    fields = {f: jnp.zeros(n) for f in _PROFILE_FIELDS}
    fields["r"] = r
    fields["temperature"] = T0 * (r / const.AU) ** -q
    scal = {f: jnp.asarray(0.0) for f in _PROFILE_SCALARS}
    return DiscProfile(**fields, **scal)


@pytest.fixture(scope="module")
def grid():
    return SphericalGrid(np.geomspace(2 * const.AU, 80 * const.AU, 17), np.linspace(np.pi / 2 - 0.6, np.pi / 2, 7),
                         np.linspace(0, 2 * np.pi, 5), mirror=True)


def test_semi_analytic_vertically_isothermal(grid):
    prof = _profile()
    T = np.asarray(rt.dust_temperature("semi-analytic", grid, profile=prof).temperature)
    R = grid.r_centres[:, None] * np.sin(grid.theta_centres)[None, :]
    np.testing.assert_allclose(T[0, :, :, 0], 300.0 * (R / const.AU) ** -0.5, rtol=1e-10)  # exact for a power law
    assert np.all(T[..., 1:] == T[..., :1])  # axisymmetric
    Tf = np.asarray(rt.semi_analytic_temperature(grid, prof, t_irr=40.0))
    assert Tf.min() == pytest.approx(40.0) and np.all(Tf >= 40.0)
    np.testing.assert_array_equal(Tf, np.maximum(T, 40.0))


def test_semi_analytic_image_gradient(grid):
    """The image is differentiable through the semi-analytic temperature (and density)."""
    silicate = rio.read_dustkappa(REF / "dustkappa_silicate.inp")
    rho = np.full((1,) + grid.shape, 1e-19)
    cam = rt.make_camera(grid, 24, 0.08, 140.0, incl_deg=45.0)

    def flux(T0):
        prof = _profile(T0)
        T = rt.semi_analytic_temperature(grid, prof, t_irr=10.0)
        return jnp.sum(rt.render_image(cam, rho, T, silicate, freq_ghz=[345.0]))

    g = jax.grad(flux)(300.0)
    h = 1e-3
    fd = (flux(300.0 + h) - flux(300.0 - h)) / (2 * h)
    assert float(g) == pytest.approx(float(fd), rel=1e-5) and float(g) > 0


def test_mcrt_2d_equals_3d_on_axisymmetric_density(grid):
    """mcrt-2d (phi-averaged) and mcrt-3d agree within MC noise on an axisymmetric model."""
    silicate = rio.read_dustkappa(REF / "dustkappa_silicate.inp")
    star = rt.Star(2 * const.R_SUN, 4000.0)
    rho = np.full((1,) + grid.shape, 1e-21)
    cfg = rt.MCConfig(n_lanes=1024)
    t2 = rt.dust_temperature("mcrt-2d", grid, rho=rho, opacities=silicate, star=star, n_packets=20_000, seed=1, config=cfg)
    t3 = rt.dust_temperature("mcrt-3d", grid, rho=rho, opacities=silicate, star=star, n_packets=20_000, seed=2, config=cfg)
    assert t2.temperature.shape == t3.temperature.shape == (1,) + grid.shape
    assert np.all(t2.temperature[..., 1:] == t2.temperature[..., :1])
    rel = np.abs(t2.temperature - t3.temperature) / t3.temperature
    sig = np.hypot(t3.mc.t_error, np.broadcast_to(t2.mc.t_error, t3.mc.t_error.shape)) / t3.temperature
    assert np.median(rel / sig) < 1.5 and np.median(rel) < 0.02
    with pytest.raises(ValueError, match="model"):
        rt.dust_temperature("lucy", grid)
    with pytest.raises(ValueError, match="profile"):
        rt.dust_temperature("semi-analytic", grid)
