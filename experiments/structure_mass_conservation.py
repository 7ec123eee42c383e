"""Gas and dust mass on the grid vs the analytic integral int 2 pi R Sigma dR for the 3 x 3
(Mdot x T_irr) 100 au discs on the default grids, a convergence study in the radial spacing, and
build timings (compile separate). Saves figures/structure_mass_conservation.png.

    python3 experiments/structure_mass_conservation.py
"""

import pathlib
import platform
import time

import matplotlib

matplotlib.use("Agg")
import jax
import matplotlib.pyplot as plt
import numpy as np

from sgdisc import dust as D
from sgdisc import grid as G
from sgdisc import structure as S
from sgdisc.disc import solve_disc

ROOT = pathlib.Path(__file__).resolve().parents[1]
MDOTS = (1e-7, 1e-6, 1e-5)
T_IRRS = (0.0, 10.0, 30.0)


def main():
    prof = solve_disc(np.array(MDOTS)[None, :], 100.0, t_irr=np.array(T_IRRS)[:, None], n_radii=256)
    print(f"machine: {platform.machine()}, jax {jax.__version__} ({jax.devices()[0].platform})")
    print(f"{'T_irr':>5} {'Mdot':>7} {'grid':>15} {'gas err':>10} {'dust/gas-0.01':>13} {'trap s':>7} {'build [s]':>9}")
    errs = []
    for i, t in enumerate(T_IRRS):
        for j, md in enumerate(MDOTS):
            p = prof[i, j]
            t0 = time.perf_counter()
            m = S.build_disc_model(p, dust=D.make_dust_params(mode="trapping"))
            dt = time.perf_counter() - t0
            dg = float(np.sum(m.grid.mass(m.rho_dust))) / m.info["mass_gas"] - 0.01
            errs.append(m.info["mass_gas_rel_error"])
            print(f"{t:5.0f} {md:7.0e} {str(m.grid.shape):>15} {m.info['mass_gas_rel_error']:+10.2e} "
                  f"{dg:+13.1e} {m.info['trapping_scale']:7.4f} {dt:9.2f}")
    print(f"max |gas mass error| on the default grids: {max(abs(e) for e in errs):.2e}")

    # convergence in Delta ln r (the remaining error is second order in the radial cell size)
    p = prof[1, 1]
    fig, ax = plt.subplots(figsize=(5.5, 4), constrained_layout=True)
    for cph in (4.0, 8.0):
        dl, er = [], []
        for cells_per_arm in (8, 12, 16, 24, 32, 48):
            g = G.choose_grid(p, m=10, cells_per_arm_r=cells_per_arm, cells_per_h=cph, min_phi=32,
                              cells_per_arm_phi=1)
            m = S.build_disc_model(p, g, dust=D.make_dust_params(n_dust=1))
            dl.append(np.max(np.diff(np.log(g.r_walls))))
            er.append(abs(m.info["mass_gas_rel_error"]))
        slope = np.polyfit(np.log(dl), np.log(er), 1)[0]
        print(f"cells_per_h = {cph:g}: dlnr {np.round(dl, 4)} |err| {np.array(er)} slope {slope:.2f}")
        ax.loglog(dl, er, "o-", label=f"{cph:g} cells per H_sg, slope {slope:.2f}")
    ax.set_xlabel(r"$\Delta \ln r$")
    ax.set_ylabel("|grid gas mass / analytic - 1|")
    ax.set_title(r"$\dot M$ = 1e-6, $T_{irr}$ = 10 K, 100 au", fontsize=9)
    ax.legend(fontsize=8)
    out = ROOT / "figures" / "structure_mass_conservation.png"
    fig.savefig(out, dpi=120)
    print(f"wrote {out.relative_to(ROOT)}")

    # build timing on the default grid: first call (compile + run) vs repeated calls (run)
    g = G.choose_grid(p, m=10)
    print(f"\nbuild_disc_model timing, grid {g.shape} ({g.n_cells} cells), 20 species, float64:")
    for mode in ("mixed", "trapping"):
        dp = D.make_dust_params(mode=mode, n_dust=20)
        S._density_fields_jit.clear_cache() if hasattr(S._density_fields_jit, "clear_cache") else None
        t0 = time.perf_counter()
        S.build_disc_model(p, g, dust=dp)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in range(3):
            S.build_disc_model(p, g, dust=dp)
        run = (time.perf_counter() - t0) / 3
        print(f"  {mode:9s} first call {first:6.2f} s, later calls {run:6.2f} s")


if __name__ == "__main__":
    main()
