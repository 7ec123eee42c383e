"""Why mcrt-3d is starved, and a hybrid that is not (docs/rt.md, "A 3D hybrid, measured").

A 40 au disc (Mdot = 1e-7 Msun/yr, 1 Msun, m from the disc mass) at 50 pc, 220 GHz, face-on,
one dust size, a beam-resolving grid (127 x 20 x 126). Total 220 GHz flux of:
  * mcrt-2d + diffusion fill-in (1e5 packets): the axisymmetric reference;
  * mcrt-3d bare and with the fill-in, at 2e4 and 1e5 packets;
  * ring-only: the 3D run's absorbed energy per gram averaged over phi in every (r, theta) ring
    (linear in the packets, so unbiased), converted to T;
  * hybrid: ring-only T, then every cell deeper than tau_R = 3 (from the pole and the inner edge)
    re-solved by 3D diffusion with the 3D (arm-following) accretion heating.
Prints the fluxes and times. Not part of the pipeline yet.

    python3 experiments/mc3d_hybrid_check.py
"""
import time

import numpy as np

import sgdisc
from sgdisc import constants as c, structure, dust as _dust, rt
from sgdisc.rt.temperature import dust_temperature, mc_heat_source
from sgdisc.rt.diffusion import diffusion_fill
from sgdisc.rt.opacity import make_dust_tables, temperature_from_emission
from sgdisc.disc import mass_ratio

p = sgdisc.solve_disc(1e-7, 40.0)
m_arms = float(structure.arms_from_mass(float(mass_ratio(p))))
m = structure.build_disc_model(p, spiral=structure.make_spiral_params(m=m_arms), dust=_dust.make_dust_params(a_max=2000.0, n_dust=1), beam_au=6.0)
kabs, ksca, g, lam = m.dust_opacities()
opac = [dict(lam_um=lam, kabs=kabs[0], ksca=ksca[0], g=g[0])]
star = rt.Star(2.325 * c.R_SUN, 4350.0, c.M_SUN)
tb = make_dust_tables(opac)
grid = m.grid; rho = np.asarray(m.rho_dust)
print("grid", grid.shape, "m", m_arms)
cam = rt.make_camera(grid, 128, pixel_arcsec=0.02, distance_pc=50.0)
def flux(T): return float(np.asarray(rt.render_image(cam, rho, T, opac, freq_ghz=[220.0], star=star))[0].sum())
t0 = time.time()
r2 = dust_temperature("mcrt-2d", grid, rho=rho, opacities=opac, star=star, n_packets=100000, seed=1, profile=p, accretion_heating=True, rho_gas=m.rho_gas, diffusion=True, tables=tb)
print("2d", time.time() - t0, flux(np.asarray(r2.temperature)))
for n in (20000, 100000):
    t0 = time.time()
    r3 = dust_temperature("mcrt-3d", grid, rho=rho, opacities=opac, star=star, n_packets=n, seed=1, profile=p, accretion_heating=True, rho_gas=m.rho_gas, diffusion=True, tables=tb)
    res = r3.mc
    print("3d", n, time.time() - t0, "fill flux", flux(np.asarray(r3.temperature)), "bare", flux(res.temperature))
    # hybrid: phi-average the absorbed energy per gram in every ring, then fill thick cells in 3D
    mass = rho * grid.volumes[None] * grid.hemisphere_factor
    e_ring = res.e_abs.sum(-1, keepdims=True) / np.maximum(mass.sum(-1, keepdims=True), 1e-300)
    T_ring = np.broadcast_to(np.asarray(temperature_from_emission(tb, e_ring)), rho.shape).copy()
    terr = np.zeros_like(T_ring)  # rings are well sampled; the fill-in picks cells by depth
    hs = mc_heat_source(grid, p, rho, m.rho_gas, "solver")
    Th, info = diffusion_fill(grid, rho, tb, T_ring, terr, hs, tau_all=3.0)
    print("   hybrid flux", flux(Th), "ring-only flux", flux(T_ring), "filled", info.fraction, "fill s", info.wall_s, flush=True)
