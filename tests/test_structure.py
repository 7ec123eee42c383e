"""3D structure: spirals, sech^2 vertical profile, dust modes, mass conservation, gradients."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgdisc import constants as const
from sgdisc import dust as D
from sgdisc import grid as G
from sgdisc import structure as S
from sgdisc.disc import DiscProfile, _PROFILE_FIELDS

AU = const.AU


def power_law_profile(n=128, r_in=1.0, r_out=100.0, r_irr=50.0, r_trunc=80.0, alpha_grav=0.05):
    """A hand-made smooth disc: T = 150 K (R/au)^-1/2, Sigma = c_s Omega/(2 pi G) (Q = 2, so
    Sigma ~ R^-1.75), alpha_grav = const inside r_irr and 0 outside (irradiation-dominated),
    Sigma = 0 beyond r_trunc (fragmentation truncation)."""
    r = np.geomspace(r_in, r_out, n) * AU
    x = r / AU
    T = 150.0 * x**-0.5
    gamma, mu = 1.4, const.MU_MOLECULAR
    cs = np.sqrt(gamma * const.K_B * T / (mu * const.M_H))
    omega = np.sqrt(const.G * const.M_SUN / r**3)
    sigma = cs * omega / (2 * np.pi * const.G)
    ag = np.where(x <= r_irr, alpha_grav, 0.0)
    beta = np.where(ag > 0, 4.0 / (9 * gamma * (gamma - 1) * np.where(ag > 0, ag, 1.0)), 0.0)
    trunc = x > r_trunc
    f = dict(r=r, omega=omega, sigma=sigma, cs=cs, temperature=T, gamma=np.full(n, gamma),
             mu=np.full(n, mu), h=cs / omega, h_sg=cs**2 / (np.pi * const.G * sigma),
             rho0=np.zeros(n), kappa=np.zeros(n), tau=np.zeros(n), cooling=np.zeros(n),
             t_cool=np.zeros(n), beta=beta, alpha_grav=ag, alpha=ag + 0.01,
             toomre_q=cs * omega / (np.pi * const.G * sigma), regime=np.zeros(n, int),
             status=np.where(trunc, 2, np.where(ag > 0, 0, 3)))
    for k in _PROFILE_FIELDS:
        if k not in ("r", "omega", "status", "toomre_q"):
            f[k] = np.where(trunc, 0.0, f[k])
    f["rho0"] = np.where(trunc, 0.0, f["sigma"] / (2 * np.where(trunc, 1.0, f["h_sg"])))
    scal = dict(mdot=1e-6 * const.MSUN_PER_YR, mstar=const.M_SUN, t_irr=0.0, r_in=r_in * AU,
                r_out=r_out * AU, alpha_visc=0.01, alpha_crit=0.1)
    return DiscProfile(**{k: jnp.asarray(v) for k, v in f.items()}, **{k: jnp.asarray(v) for k, v in scal.items()})


@pytest.fixture(scope="module")
def prof():
    return power_law_profile()


def test_azimuthal_mean_equals_1d_sigma(prof):
    sp = S.make_spiral_params(m=10)
    R = jnp.geomspace(1.5, 79.0, 40)[:, None] * AU
    phi = (jnp.arange(256) + 0.5) * 2 * jnp.pi / 256
    sig = S.surface_density(prof, R, phi[None, :], sp)
    sig1d = S.profile_at(prof, R[:, 0])["sigma"]
    np.testing.assert_allclose(jnp.mean(sig, axis=1), sig1d, rtol=1e-12)
    # inside r_irr there is a real perturbation of amplitude alpha_grav^1/2
    inner = np.asarray(R[:, 0] < 49 * AU)
    amp = (jnp.max(sig, axis=1) - jnp.min(sig, axis=1)) / (2 * sig1d)
    np.testing.assert_allclose(np.asarray(amp)[inner], math.sqrt(0.05), rtol=1e-3)
    # radii with alpha_grav = 0 carry no spiral
    outer = np.asarray((R[:, 0] > 51 * AU) & (R[:, 0] < 79 * AU))
    np.testing.assert_allclose(np.asarray(sig)[outer], np.broadcast_to(np.asarray(sig1d)[outer, None], (outer.sum(), 256)), rtol=1e-14)


def test_spiral_maxima_lie_on_theta_sp(prof):
    sp = S.make_spiral_params(m=10)
    phi = jnp.linspace(0, 2 * jnp.pi, 200001)[:-1]
    for R_au in (3.0, 13.5, 27.0, 45.0):
        R = R_au * AU
        sig = S.surface_density(prof, jnp.full_like(phi, R), phi, sp)
        phi_max = float(phi[jnp.argmax(sig)])
        theta_sp = math.log(R_au / 13.5) / 0.38
        # maxima at phi = theta_sp + 2 pi k / m
        d = (phi_max - theta_sp) * 10 / (2 * math.pi)
        assert abs(d - round(d)) * 2 * math.pi / 10 < 1e-4


def test_vertical_profile_integrates_to_sigma(prof):
    sp = S.make_spiral_params(m=7)
    for R_au, phi in ((2.0, 0.3), (20.0, 2.0), (60.0, 5.0)):
        R = R_au * AU
        h = float(S.profile_at(prof, jnp.asarray(R))["h_sg"])
        # trapezoid on a uniform grid: exponentially accurate for an analytic integrand on the line
        z = jnp.linspace(-40 * h, 40 * h, 40001)
        rho = S.gas_density(prof, jnp.full_like(z, R), z, jnp.full_like(z, phi), sp)
        col = float(jnp.sum(0.5 * (rho[1:] + rho[:-1]) * jnp.diff(z)))
        ref = float(S.surface_density(prof, jnp.asarray(R), jnp.asarray(phi), sp))
        assert col == pytest.approx(ref, rel=1e-9)
    # the cell average telescopes: sum over a partition of z of <sech^2> dz = h [tanh]
    z = jnp.array([0.0, 0.1, 0.5, 1.3, 4.0, 30.0])
    avg = S.sech2_cell_average(z[:-1], z[1:], 1.0)
    assert float(jnp.sum(avg * jnp.diff(z))) == pytest.approx(math.tanh(30.0), rel=1e-14)
    assert float(S.sech2_cell_average(0.2, 0.2 + 1e-7, 1.0)) == pytest.approx(1 / math.cosh(0.2) ** 2, rel=1e-6)


@pytest.fixture(scope="module")
def models(prof):
    grid = G.choose_grid(prof, m=10)
    sp = S.make_spiral_params(m=10)
    out = {}
    for mode in ("mixed", "trapping"):
        out[mode] = S.build_disc_model(prof, grid, spiral=sp, dust=D.make_dust_params(mode=mode))
    return out


def test_mass_conservation_on_grid(models, prof):
    m = models["mixed"]
    ref = S.analytic_gas_mass(prof)
    # the analytic reference: int 2 pi R Sigma dR of the power law to r_trunc (interpolated profile)
    x0, x1 = 1.0, float(prof.r[np.nonzero(np.asarray(prof.sigma))[0][-1]] / AU)
    sig0 = float(prof.sigma[0])  # Sigma = sig0 x^-1.75 (exactly, by construction)
    exact = 2 * np.pi * sig0 * AU**2 * (x1**0.25 - x0**0.25) / 0.25
    assert ref == pytest.approx(exact, rel=1e-7)
    mg = m.grid.mass(m.rho_gas)
    assert abs(mg / ref - 1) < 1e-3
    assert m.info["mass_gas_rel_error"] == pytest.approx(mg / ref - 1, rel=1e-9)
    for mode, mdl in models.items():
        md = float(np.sum(mdl.grid.mass(mdl.rho_dust)))
        assert md / mdl.grid.mass(mdl.rho_gas) == pytest.approx(0.01, rel=1e-12), mode
    # mixed mode: each bin its MRN share everywhere
    f = np.asarray(D.mrn_mass_fractions(m.a_walls, 3.5))
    np.testing.assert_allclose(m.grid.mass(m.rho_dust) / m.grid.mass(m.rho_gas), 0.01 * f, rtol=1e-12)


def test_trapping_mode(models, prof):
    m = models["trapping"]
    assert m.info["trapping_scale"] != pytest.approx(1.0, abs=1e-3)  # the rescaling did something
    # arm crests are dust-rich, troughs dust-poor (before rescaling 0.02 vs 0.001)
    sp = m.spiral
    R = jnp.asarray(20.0 * AU)
    th = math.log(20.0 / 13.5) / 0.38
    md = S.midplane_dust(prof, jnp.array([R, R]), jnp.array([th, th + math.pi / 10]), sp, m.dust,
                         scale=m.info["trapping_scale"])
    ratio = np.asarray(md["ratio"])
    np.testing.assert_allclose(ratio, np.array([0.02, 0.001]) * m.info["trapping_scale"], rtol=1e-12)
    np.testing.assert_allclose(np.sum(np.asarray(md["fraction"]), axis=0), ratio, rtol=1e-12)
    # on the grid: the local sum over species of rho_i / rho_gas equals the local ratio
    rg = m.rho_gas
    ok = rg > 1e-3 * rg.max()
    loc = np.sum(m.rho_dust, axis=0)[ok] / rg[ok]
    assert loc.min() >= 0.001 * m.info["trapping_scale"] * (1 - 1e-9)
    assert loc.max() <= 0.02 * m.info["trapping_scale"] * (1 + 1e-9)
    # Stokes numbers: St = rho_s a Omega / (rho_mid c_s) by hand at one point
    loc1 = S.profile_at(prof, R)
    sig = S.surface_density(prof, R, jnp.asarray(th), sp)
    rho_mid = sig / (2 * loc1["h_sg"])
    st_ref = 3.3 * m.a_centres * loc1["omega"] / (rho_mid * loc1["cs"])
    np.testing.assert_allclose(np.asarray(md["st"])[:, 0], st_ref, rtol=1e-12)


def test_amplitude_modes_and_clipping(prof):
    R = jnp.geomspace(1.5, 75.0, 30) * AU
    fixed = S.make_spiral_params(m=10, amplitude="fixed_beta", beta_fixed=6.0)
    A, clip = S.spiral_amplitude_at(S.profile_at(prof, R), fixed)
    np.testing.assert_allclose(A, 6.0**-0.5, rtol=1e-14)  # everywhere Sigma > 0, alpha_grav or not
    beta_mode = S.make_spiral_params(m=10, amplitude="beta")
    A, _ = S.spiral_amplitude_at(S.profile_at(prof, R), beta_mode)
    inner = np.asarray(R < 49 * AU)
    beta = 4.0 / (9 * 1.4 * 0.4 * 0.05)
    np.testing.assert_allclose(np.asarray(A)[inner], beta**-0.5, rtol=1e-12)
    assert np.all(np.asarray(A)[~inner & np.asarray(R > 51 * AU)] == 0)
    # alpha_grav = 2 gives A = sqrt(2) > 1: clipped to 1 and flagged, Sigma >= 0
    big = power_law_profile(alpha_grav=2.0)
    A, clip = S.spiral_amplitude_at(S.profile_at(big, R), S.make_spiral_params(m=4))
    assert np.all(np.asarray(A)[inner] == 1.0) and np.all(np.asarray(clip)[inner])
    grid = G.make_disc_grid(1 * AU, 40 * AU, n_r=20, n_theta=8, n_phi=24, psi_max=0.6, dpsi0=0.01)
    m = S.build_disc_model(big, grid, spiral=S.make_spiral_params(m=4), dust=D.make_dust_params(n_dust=3))
    assert m.info["n_clipped_cells"] > 0
    assert np.all(m.rho_gas >= 0)


def test_axisymmetric_grid_holds_the_azimuthal_mean(prof):
    g1 = G.make_disc_grid(1 * AU, 80 * AU, n_r=30, n_theta=10, n_phi=1, psi_max=0.5, dpsi0=0.01)
    g32 = G.make_disc_grid(1 * AU, 80 * AU, n_r=30, n_theta=10, n_phi=32, psi_max=0.5, dpsi0=0.01)
    dp = D.make_dust_params(n_dust=2)
    m1 = S.build_disc_model(prof, g1, spiral=S.make_spiral_params(m=10), dust=dp)
    m32 = S.build_disc_model(prof, g32, spiral=S.make_spiral_params(m=10), dust=dp)
    assert m1.info["spiral_dropped"] == 1 and m32.info["spiral_dropped"] == 0
    np.testing.assert_allclose(m1.rho_gas[..., 0], m32.rho_gas.mean(axis=-1), rtol=1e-12, atol=1e-300)


def test_m_from_disc_mass(prof):
    grid = G.make_disc_grid(1 * AU, 80 * AU, n_r=10, n_theta=4, n_phi=16, psi_max=0.6)
    m = S.build_disc_model(prof, grid, spiral=S.make_spiral_params(m="auto"), dust=D.make_dust_params(n_dust=2))
    q = S.analytic_gas_mass(prof) / const.M_SUN
    assert m.spiral.m == max(2, round(1 / q))
    assert S.arms_from_mass(0.9) == 2 and S.arms_from_mass(0.1) == 10 and S.arms_from_mass(0.26) == 4


def test_bad_input_raises(prof):
    for bad in (0, -3, 2.5, "many"):
        with pytest.raises(ValueError, match="m must be"):
            S.make_spiral_params(m=bad)
    with pytest.raises(ValueError, match="amplitude"):
        S.make_spiral_params(amplitude="huge")
    with pytest.raises(ValueError, match="m must be"):
        S.build_disc_model(prof, spiral=S.SpiralParams(m=0.0))
    with pytest.raises(ValueError, match="a_max"):
        S.build_disc_model(prof, dust=D.DustParams(a_min=1e-3, a_max=1e-4))
    with pytest.raises(ValueError, match="n_dust"):
        S.build_disc_model(prof, dust=D.DustParams(n_dust=0))
    g8 = G.make_disc_grid(1 * AU, 80 * AU, n_r=4, n_theta=3, n_phi=8, psi_max=0.5)
    with pytest.raises(ValueError, match="n_phi"):
        S.build_disc_model(prof, g8, spiral=S.make_spiral_params(m=10))
    with pytest.raises(ValueError, match="single disc"):
        batched = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), prof)
        S.build_disc_model(batched)


def test_grid_chooser_defaults(prof):
    g = G.choose_grid(prof, m=10)
    hr = np.asarray(prof.h_sg / prof.r)[np.asarray(prof.sigma) > 0]
    psi = np.pi / 2 - g.theta_walls
    assert g.mirror and psi[-1] == 0.0
    assert psi[-2] == pytest.approx(hr.min() / 4, rel=1e-6)  # 4 cells per smallest scale height
    assert psi[0] == pytest.approx(min(5 * hr.max(), np.pi / 2 - 0.05), rel=1e-9)
    r_edge = float(prof.r[np.nonzero(np.asarray(prof.sigma))[0][-1]])
    assert np.any(np.isclose(g.r_walls, r_edge, rtol=1e-12))  # truncation radius is a wall
    assert np.max(np.diff(np.log(g.r_walls))) <= 2 * np.pi * 0.38 / 80 * (1 + 1e-9)
    assert g.shape[2] == 120
    gb = G.choose_grid(prof, m=10, beam_au=5.0)
    assert gb.shape[0] > g.shape[0] and gb.shape[2] > g.shape[2]
    with pytest.raises(ValueError, match="max_cells"):
        G.choose_grid(prof, m=10, max_cells=1000)


def test_cartesian_sampling(models, prof):
    m = models["mixed"]
    x = jnp.linspace(-70, 70, 41) * AU
    X, Y = jnp.meshgrid(x, x)
    sig = S.surface_density_map(prof, X, Y, m.spiral)
    R = np.hypot(X, Y)
    phi = np.mod(np.arctan2(Y, X), 2 * np.pi)
    np.testing.assert_allclose(sig, S.surface_density(prof, jnp.asarray(R), jnp.asarray(phi), m.spiral), rtol=1e-12)
    # nearest-cell lookup returns the value of the containing cell
    g = m.grid
    i, j, k = 40, g.shape[1] - 2, 7
    r, th, ph = g.r_centres[i], g.theta_centres[j], g.phi_centres[k]
    pt = (r * np.sin(th) * np.cos(ph), r * np.sin(th) * np.sin(ph), -r * np.cos(th))
    assert S.sample_cartesian(g, m.rho_gas, *pt) == m.rho_gas[i, j, k]  # mirrored: |z|
    assert S.sample_cartesian(g, m.rho_gas, 1e3 * AU, 0.0, 0.0) == 0.0


def _small_setup():
    grid = G.make_disc_grid(2 * AU, 40 * AU, n_r=12, n_theta=6, n_phi=16, psi_max=0.6, dpsi0=0.02)
    R, _, phi = S.cylindrical_coordinates(grid)
    z0, z1 = S.cell_height_ranges(grid)
    w = jnp.asarray(np.random.default_rng(0).uniform(size=(5,) + grid.shape))
    return grid, jnp.asarray(grid.r_centres[:, None, None]), jnp.asarray(R), jnp.asarray(z0), jnp.asarray(z1), jnp.asarray(phi), jnp.asarray(grid.volumes), w


@pytest.mark.parametrize("mode", ["mixed", "trapping"])
def test_density_gradient_in_a_max(prof, mode):
    grid, r, R, z0, z1, phi, vol, w = _small_setup()
    sp = S.SpiralParams(m=4.0)

    def F(log_amax):
        dp = D.DustParams(a_max=jnp.exp(log_amax), n_dust=5, mode=mode)
        _, rd, _ = S.density_fields(prof, r, R, z0, z1, phi, vol, 2.0, sp, dp)
        return jnp.sum(w * rd * vol) / const.M_SUN

    x = math.log(0.2)
    g = jax.jit(jax.grad(F))(x)
    h = 1e-5
    Fj = jax.jit(F)
    fd = (Fj(x + h) - Fj(x - h)) / (2 * h)
    assert np.isfinite(float(g)) and abs(float(g)) > 0
    assert float(g) == pytest.approx(float(fd), rel=1e-6)


@pytest.mark.slow  # default suite <= 6 min (issue 13): the solver's implicit gradient stays in tests/test_disc.py::test_gradients_match_finite_differences
def test_density_gradient_in_mdot_through_solver():
    """d(weighted dust mass)/d ln Mdot through sgdisc.disc's solver equals a central difference."""
    from sgdisc.disc import solve_disc_cgs

    def prof_of(mdot):
        return solve_disc_cgs(mdot, const.M_SUN, 10.0, 0.01, AU, 100 * AU, preset="physical", n_radii=32)

    grid, r, R, z0, z1, phi, vol, w = _small_setup()
    sp = S.SpiralParams(m=4.0)
    dp = D.DustParams(n_dust=5, mode="trapping")

    def F(lm):
        rg, rd, _ = S.density_fields(prof_of(jnp.exp(lm)), r, R, z0, z1, phi, vol, 2.0, sp, dp)
        return jnp.sum(w * rd * vol) / const.M_SUN + jnp.sum(w[0] * rg * vol) / const.M_SUN

    x = math.log(1e-6 * const.MSUN_PER_YR)
    g = jax.jit(jax.grad(F))(x)
    h = 1e-4
    Fj = jax.jit(F)
    fd = (Fj(x + h) - Fj(x - h)) / (2 * h)
    assert np.isfinite(float(g)) and abs(float(g)) > 0
    assert float(g) == pytest.approx(float(fd), rel=1e-5)


def test_real_profile_mass_conservation():
    """Grid gas mass vs the analytic integral for a solver profile (Mdot = 1e-6, 100 au, T_irr = 10 K)."""
    from sgdisc.disc import solve_disc

    p = solve_disc(1e-6, 100.0, t_irr=10.0, n_radii=64)
    m = S.build_disc_model(p, dust=D.make_dust_params(mode="trapping"))
    assert abs(m.info["mass_gas_rel_error"]) < 1e-3
    assert float(np.sum(m.grid.mass(m.rho_dust))) / m.info["mass_gas"] == pytest.approx(0.01, rel=1e-12)
    assert dataclasses.is_dataclass(m)


def test_interp_columns_is_jnp_interp_per_column():
    # profile_at's one-pass interpolation (issue 16): the same arithmetic as jnp.interp for each
    # column, end values beyond the nodes, and the same derivatives (values to rounding)
    xp = jnp.log(jnp.geomspace(1.0, 80.0, 37))
    table = jnp.stack([jnp.sin(3 * xp), xp**2, jnp.where(xp > 2.0, 0.0, 1.0)], axis=-1)
    x = jnp.concatenate([jnp.linspace(-1.0, 5.0, 301), xp, jnp.array([-jnp.inf, xp[0], xp[-1]])])
    got = S.interp_columns(x, xp, table)
    want = jnp.stack([jnp.interp(x, xp, table[:, j]) for j in range(3)], axis=-1)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-15, atol=1e-15)  # 1-2 ulp: fusion order
    xi = x[:301]
    ga = jax.grad(lambda t, u: jnp.sum(jnp.sin(S.interp_columns(u, xp, t))), argnums=(0, 1))(table, xi)
    gb = jax.grad(lambda t, u: jnp.sum(jnp.sin(jnp.stack([jnp.interp(u, xp, t[:, j]) for j in range(3)], -1))),
                  argnums=(0, 1))(table, xi)
    for u, v in zip(ga, gb):
        np.testing.assert_allclose(np.asarray(u), np.asarray(v), rtol=1e-12, atol=1e-12)


def test_profile_at_fields_and_extra_columns(prof):
    R = jnp.geomspace(0.5, 120.0, 257) * const.AU
    full = S.profile_at(prof, R)
    part = S.profile_at(prof, R, ("sigma", "beta"), extra={"t": prof.temperature})
    assert set(part) == {"sigma", "beta", "t", "valid"}
    for k in ("sigma", "beta", "valid"):
        np.testing.assert_array_equal(np.asarray(part[k]), np.asarray(full[k]))
    np.testing.assert_allclose(np.asarray(part["t"]),
                               np.interp(np.log(np.asarray(R)), np.log(np.asarray(prof.r)), np.asarray(prof.temperature)),
                               rtol=1e-13)
    with pytest.raises(ValueError, match="unknown fields"):
        S.profile_at(prof, R, ("sigma", "density"))
    with pytest.raises(ValueError, match="shadow"):
        S.profile_at(prof, R, ("sigma",), extra={"sigma": prof.sigma})
