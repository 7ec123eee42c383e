"""The diffusion fill-in of starved optically thick Monte Carlo cells (sgdisc.rt.diffusion)."""

import numpy as np
import pytest

from sgdisc import constants as const
from sgdisc.grid import SphericalGrid
from sgdisc.rt.diffusion import diffusion_fill, rosseland_extinction
from sgdisc.rt.opacity import make_dust_tables

KAPPA = 1.0e3  # grey absorption [cm^2/g]
RHO = 1.0e-10  # g/cm^3
N_R = 48
N_BC = 2  # outermost radial cells: well sampled, the Dirichlet boundary


def _grey_tables():
    lam = np.geomspace(0.1, 1e4, 60)
    return make_dust_tables({"lam_um": lam, "kabs": np.full(lam.size, KAPPA), "ksca": np.zeros(lam.size),
                             "g": np.zeros(lam.size)})


def _shell(n_theta=6, n_phi=1):
    r = np.linspace(1.0, 2.0, N_R + 1) * const.AU
    th = np.linspace(0.0, np.pi, n_theta + 1)
    ph = np.linspace(0.0, 2 * np.pi, n_phi + 1)
    return SphericalGrid(r, th, ph, mirror=False)


def _starved(grid, t_bc=100.0):
    """MC-like input: the outer N_BC radial cells well sampled at t_bc, the rest starved (T ~ 1 K)."""
    T = np.full((1,) + grid.shape, 1.0)
    terr = np.full_like(T, 5.0)
    T[:, -N_BC:] = t_bc
    terr[:, -N_BC:] = 1e-3 * t_bc
    visits = np.full(grid.shape, 5)
    visits[-N_BC:] = 10_000
    return T, terr, visits


def test_rosseland_mean_of_grey_dust_is_rho_kappa():
    tb = _grey_tables()
    chi = rosseland_extinction(tb, np.full((1, 4), RHO), np.array([10.0, 100.0, 1e3, 3e3]))
    np.testing.assert_allclose(chi, RHO * KAPPA, rtol=1e-12)


@pytest.mark.parametrize("n_phi", [1, 4])
def test_heated_shell_matches_the_analytic_diffusion_profile(n_phi):
    """Uniform heating q in a grey shell r1 < r < r_b, no flux through r1, u = T_b^4 at r_b:
    u(r) = u_b + q/(3D) [(r_b^2 - r^2)/2 + r1^3 (1/r_b - 1/r)], D = 4 sigma/(3 rho kappa).
    Second-order finite volumes on 46 cells: 0.3 % in T is the discretisation error budget."""
    grid = _shell(n_phi=n_phi)
    rho = np.full((1,) + grid.shape, RHO)
    T, terr, visits = _starved(grid)
    q = 3e-14  # erg cm^-3 s^-1
    L = q * grid.volumes * np.where(np.arange(N_R)[:, None, None] < N_R - N_BC, 1.0, 0.0)
    Tf, info = diffusion_fill(grid, rho, _grey_tables(), T, terr, L, visits=visits)
    assert info.n_filled == (N_R - N_BC) * grid.shape[1] * n_phi
    D = 4 * const.SIGMA_SB / (3 * RHO * KAPPA)
    r1, rb = grid.r_walls[0], grid.r_centres[N_R - N_BC]
    r = grid.r_centres[: N_R - N_BC]
    u = 100.0 ** 4 + q / (3 * D) * ((rb ** 2 - r ** 2) / 2 + r1 ** 3 * (1 / rb - 1 / r))
    assert u[0] > 20 * 100.0 ** 4  # a real temperature rise (x2.1 in T), not a flat profile
    got = Tf[0, : N_R - N_BC]
    np.testing.assert_allclose(got, np.broadcast_to((u ** 0.25)[:, None, None], got.shape), rtol=3e-3)
    # energy: what is generated inside leaves through the boundary
    assert info.flux_out == pytest.approx(info.heat_in, rel=1e-8)
    assert info.heat_in == pytest.approx(L.sum(), rel=1e-12)


def test_well_sampled_and_optically_thin_cells_keep_their_monte_carlo_temperature():
    grid = _shell()
    rho = np.full((1,) + grid.shape, RHO)
    T, terr, visits = _starved(grid)
    # a thin shell: the same cells, 1e-8 of the density, tau from the pole ~ 0.1: nothing is filled
    thin, info_thin = diffusion_fill(grid, rho * 1e-8, _grey_tables(), T, terr, None, visits=visits)
    assert info_thin.n_filled == 0
    np.testing.assert_array_equal(thin, T)
    # thick: the starved cells are filled, the well-sampled boundary cells are untouched (bitwise)
    thick, info = diffusion_fill(grid, rho, _grey_tables(), T, terr, None, visits=visits)
    np.testing.assert_array_equal(thick[:, -N_BC:], T[:, -N_BC:])
    # no heating: the interior relaxes to the boundary temperature (isothermal cavity)
    np.testing.assert_allclose(thick[:, :-N_BC], 100.0, rtol=1e-9)
    assert info.flux_out == pytest.approx(0.0, abs=1e-6 * const.SIGMA_SB * 100.0 ** 4 * const.AU ** 2)


def test_mirrored_midplane_carries_no_flux():
    """A mirrored half-shell with the heating of both hemispheres gives the full shell's answer."""
    r = np.linspace(1.0, 2.0, N_R + 1) * const.AU
    full = SphericalGrid(r, np.linspace(0, np.pi, 7), np.array([0.0, 2 * np.pi]))
    half = SphericalGrid(r, np.linspace(0, np.pi / 2, 4), np.array([0.0, 2 * np.pi]), mirror=True)
    out = []
    for g in (full, half):
        rho = np.full((1,) + g.shape, RHO)
        T, terr, visits = _starved(g)
        L = 3e-14 * g.volumes * g.hemisphere_factor * (np.arange(N_R) < N_R - N_BC)[:, None, None]
        out.append(diffusion_fill(g, rho, _grey_tables(), T, terr, L, visits=visits)[0])
    np.testing.assert_allclose(out[1][0, :, :, 0], out[0][0, :, :3, 0], rtol=1e-8)


def test_tau_all_fills_deep_cells_whatever_their_statistics():
    """tau_all: deep cells are filled even when well sampled; the cells within tau_all of the
    grid's inner edge (the directly illuminated rim) keep their MC values."""
    grid = _shell()
    rho = np.full((1,) + grid.shape, RHO * 1e-4)  # tau ~ 150 per shell width
    T = np.full((1,) + grid.shape, 100.0)
    terr = np.full_like(T, 1e-3)  # everything well sampled
    visits = np.full(grid.shape, 10_000)
    Tf, info = diffusion_fill(grid, rho, _grey_tables(), T, terr, None, visits=visits)
    assert info.n_filled == 0
    Tf, info = diffusion_fill(grid, rho, _grey_tables(), T, terr, None, visits=visits, tau_all=3.0)
    chi_dr = RHO * 1e-4 * KAPPA * np.diff(grid.r_walls)
    inner = np.cumsum(chi_dr) - 0.5 * chi_dr <= 3.0
    assert inner.any() and not info.filled[inner].any()
    assert info.filled[~inner].any()
    np.testing.assert_allclose(Tf, 100.0, rtol=1e-9)  # isothermal boundary, no heating


def test_a_grid_of_both_hemispheres_measures_depth_from_its_nearer_surface():
    """On a grid of both hemispheres (mirror False) a cell's optical depth is counted from the
    nearer theta edge, so the cells chosen for filling are the mirror image of each other and the
    mirrored half-grid's choice, and the temperatures agree with it. Counted from the north pole
    alone, every southern cell lay below the whole northern disc and thin southern cells near the
    south pole were filled (case G's full-sphere grid read 1.5x hot at 20-40 au)."""
    r = np.linspace(1.0, 2.0, N_R + 1) * const.AU
    full = SphericalGrid(r, np.linspace(0, np.pi, 13), np.array([0.0, 2 * np.pi]))
    half = SphericalGrid(r, np.linspace(0, np.pi / 2, 7), np.array([0.0, 2 * np.pi]), mirror=True)
    out = []
    for g in (full, half):
        tc = 0.5 * (g.theta_walls[1:] + g.theta_walls[:-1])
        # a disc: thick within ~0.3 rad of the midplane, thin towards the poles
        rho = (RHO * 1e-3 * np.exp(-(((tc - np.pi / 2) / 0.3) ** 2)))[None, None, :, None] * np.ones((1,) + g.shape)
        T, terr, visits = _starved(g)
        out.append(diffusion_fill(g, rho, _grey_tables(), T, terr, None, visits=visits))
    (T_full, i_full), (T_half, i_half) = out
    assert 0 < i_half.n_filled < N_R * 6  # some cells near the poles are too thin to fill
    np.testing.assert_array_equal(i_full.filled, i_full.filled[:, ::-1])
    np.testing.assert_array_equal(i_full.filled[:, :6], i_half.filled)
    np.testing.assert_allclose(T_full[0, :, :6], T_half[0], rtol=1e-8)
