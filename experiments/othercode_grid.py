"""Is the other code's data converged in its grid? (issue 16; docs/fit.md, "The data remade".)
sgdisc's Monte Carlo temperature (as the fit's loop runs it: mcrt-2d, fidelity.mc_config, the
diffusion fill-in, star only) of one disc of the model family on different (r, theta) grids:

  data grid        the walls of the other-code dataset (tests/data/othercode/case_X/temperature.npz:
                   Hyperion's full-sphere grid, theta cells growing ~1.35x away from the midplane)
  fit grid         sgdisc.grid.choose_grid (what sgdisc.fit_mc.full_model_image builds; 1.15x)
  and the fit grid with finer / coarser theta cells (growth, cells_per_h), and the data's r walls
  with the fit's theta walls and the reverse, to say which of r and theta matters.

The number compared is the mass-weighted T per cylindrical-radius band, beside Hyperion's own on
the data grid. The disc is the data's (sgdisc.disc.solve_disc at the truth, r_in = 1 au) on
every grid, so only the cells differ.

    python3 experiments/othercode_grid.py [--case K] [--packets 300000] [--replot]

Prints a table, writes experiments/othercode_grid.json and figures/othercode_grid.png.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "othercode"
OUT = ROOT / "experiments" / "othercode_grid.json"
FIG = ROOT / "figures" / "othercode_grid.png"
EDGES_AU = (1.0, 3.0, 6.0, 12.0, 24.0, 36.0, 48.0, 60.0)


def mass_weighted_t(grid, rho, temperature, edges_au) -> np.ndarray:
    """Sum(rho T V) / sum(rho V) over the cells whose centre's cylindrical radius is in each band."""
    from sgdisc import constants as const

    vol = grid.volumes
    rc, tc = grid.r_centres, grid.theta_centres
    big_r = np.broadcast_to((rc[:, None] * np.sin(tc)[None, :] / const.AU)[:, :, None], vol.shape).ravel()
    w = (rho * vol).ravel()
    num = np.histogram(big_r, edges_au, weights=w * temperature.ravel())[0]
    den = np.histogram(big_r, edges_au, weights=w)[0]
    return num / np.maximum(den, 1e-300)


def run(case: str, packets: int) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    from sgdisc import constants as const
    from sgdisc import dust as _dust
    from sgdisc import fidelity, rt, structure
    from sgdisc.disc import solve_disc
    from sgdisc.grid import SphericalGrid, choose_grid

    truth = json.loads((DATA / f"case_{case}" / "truth.json").read_text())
    tz = np.load(DATA / f"case_{case}" / "temperature.npz")
    sd, m = truth["star"], int(truth["m"])
    star = rt.Star(sd["radius_rsun"] * const.R_SUN, sd["teff_k"], sd["mass_msun"] * const.M_SUN)
    prof = solve_disc(truth["mdot_msun_yr"], truth["r_out_au"], mstar=sd["mass_msun"], preset=truth["preset"])
    spiral = structure.make_spiral_params(m=m)
    dustp = _dust.make_dust_params(n_dust=1)
    phi = np.linspace(0.0, 2 * np.pi, 12 * m + 1)
    rw_data, tw_data = tz["r_walls_au"] * const.AU, tz["theta_walls"]
    fit_grid = choose_grid(prof, m=float(m), b=float(truth["spiral"]["b"]))
    rw_fit, tw_fit = np.asarray(fit_grid.r_walls), np.asarray(fit_grid.theta_walls)
    edges = np.array(EDGES_AU)

    def grid_of(rw, tw, mirror):
        return SphericalGrid(r_walls=rw, theta_walls=tw, phi_walls=phi, mirror=mirror)

    grids = {"data grid": grid_of(rw_data, tw_data, False),
             "data r, fit theta": grid_of(rw_data, tw_fit, True),
             "fit r, data theta": grid_of(rw_fit, tw_data, False),
             "fit grid": fit_grid}
    for name, kw in (("fit, theta growth 1.07", dict(growth=1.07)),
                     ("fit, growth 1.07, 8 cells/H", dict(growth=1.07, cells_per_h=8.0)),
                     ("fit, theta growth 1.35", dict(growth=1.35))):
        grids[name] = choose_grid(prof, m=float(m), b=float(truth["spiral"]["b"]), **kw)
    rows = {}
    for name, g in grids.items():
        dm = structure.build_disc_model(prof, g, spiral=spiral, dust=dustp)
        rho = np.asarray(dm.rho_dust)
        rho = rho if rho.ndim == 4 else rho[None]
        kabs, ksca, gg, lam = dm.dust_opacities()
        opac = [dict(lam_um=lam, kabs=kabs[0], ksca=ksca[0], g=gg[0])]
        t0 = time.perf_counter()
        T = rt.dust_temperature("mcrt-2d", g, rho=rho, opacities=opac, star=star, t_irr=0.0, n_packets=int(packets),
                                key=jax.random.PRNGKey(0), profile=prof, accretion_heating=False,
                                rho_gas=np.asarray(dm.rho_gas), config=fidelity.mc_config(), diffusion=True,
                                tau_all=fidelity.MC_TAU_ALL)
        ts = np.asarray(T.temperature)
        ts = ts if ts.ndim == 4 else ts[None]
        rows[name] = dict(shape=list(g.shape), mirror=bool(g.mirror),
                          theta_max_deg=float(90 - np.degrees(np.asarray(g.theta_walls)[0])),
                          t_mass_weighted_k=mass_weighted_t(g, rho[0], ts[0], edges).tolist(),
                          diffusion_fraction=None if T.diffusion is None else float(T.diffusion.fraction),
                          seconds=time.perf_counter() - t0)
        print(f"  {name}: {g.shape}, {rows[name]['seconds']:.0f} s", flush=True)
    g = grids["data grid"]
    rho = np.asarray(structure.build_disc_model(prof, g, spiral=spiral, dust=dustp).rho_dust)
    rho = rho if rho.ndim == 4 else rho[None]
    t_h = np.broadcast_to(tz["t_r_theta_k"][:, :, None], rho[0].shape)
    hyperion = mass_weighted_t(g, rho[0], t_h, edges).tolist()
    return dict(case=case, packets=int(packets), edges_au=list(EDGES_AU), hyperion_on_data_grid=hyperion, rows=rows)


def report(res):
    e = res["edges_au"]
    bands = [f"{a:.0f}-{b:.0f}" for a, b in zip(e[:-1], e[1:])]
    print(f"case {res['case']}: mass-weighted T [K] per cylindrical-radius band [au] ({res['packets']} packets)")
    print(f"| grid | cells (r, theta, phi) | {' | '.join(bands)} | T / fit grid's, 6-36 au |")
    print("|---|---|" + "---|" * len(bands) + "---|")
    ref = np.array(res["rows"]["fit grid"]["t_mass_weighted_k"])
    sel = slice(2, 5)
    for name, r in [("Hyperion on the data grid", None)] + list(res["rows"].items()):
        t = np.array(res["hyperion_on_data_grid"] if r is None else r["t_mass_weighted_k"])
        q = t[sel] / ref[sel]
        shape = "data grid" if r is None else " x ".join(map(str, r["shape"]))
        print(f"| {name} | {shape} | {' | '.join(f'{x:.1f}' for x in t)} | {q.min():.3f}-{q.max():.3f} |")


def plot(res):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    e = np.array(res["edges_au"])
    mid = np.sqrt(e[1:] * e[:-1])
    ref = np.array(res["rows"]["fit grid"]["t_mass_weighted_k"])
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.semilogx(mid, np.array(res["hyperion_on_data_grid"]) / ref, "k-o", label="Hyperion, data grid")
    for name, r in res["rows"].items():
        ax.semilogx(mid, np.array(r["t_mass_weighted_k"]) / ref, "-", marker=".", label=f"sgdisc MC, {name}")
    ax.axhline(1, color="0.5", lw=0.6)
    ax.set_xlabel("R [au]")
    ax.set_ylabel("mass-weighted T / sgdisc on the fit's grid")
    ax.set_title(f"case {res['case']}: the same disc on different grids")
    ax.set_ylim(0.6, 1.15)
    ax.set_xticks([2, 5, 10, 20, 50])
    ax.set_xticklabels(["2", "5", "10", "20", "50"])
    ax.minorticks_off()
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    FIG.parent.mkdir(exist_ok=True)
    fig.savefig(FIG, dpi=120)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="K")
    ap.add_argument("--packets", type=int, default=300_000)
    ap.add_argument("--replot", action="store_true", help="the table and figure from the committed JSON")
    a = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT / "experiments"))
    if a.replot:
        res = json.loads(OUT.read_text())
    else:
        res = run(a.case, a.packets)
        OUT.write_text(json.dumps(res, indent=1))
    report(res)
    plot(res)
    print(f"wrote {OUT} and {FIG}")


if __name__ == "__main__":
    main()
