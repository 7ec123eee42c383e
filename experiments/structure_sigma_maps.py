"""Face-on log Sigma maps of a 100 au disc for three Mdot x T_irr in {0, 10, 30} K
(after Hall et al. 2016 Fig. 3 / thesis Fig. 6.3): spirals with A = alpha_grav^1/2, m = 10,
a = 13.5 au, b = 0.38. Saves figures/structure_sigma_maps.png.

    python3 experiments/structure_sigma_maps.py
"""

import pathlib
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import jax.numpy as jnp

from sgdisc import constants as const
from sgdisc import structure as S
from sgdisc.disc import solve_disc, mass_ratio

ROOT = pathlib.Path(__file__).resolve().parents[1]
MDOTS = (1e-7, 1e-6, 1e-5)
T_IRRS = (0.0, 10.0, 30.0)


def main(n_pix=301):
    t0 = time.perf_counter()
    prof = solve_disc(np.array(MDOTS)[None, :], 100.0, t_irr=np.array(T_IRRS)[:, None], n_radii=256)
    print(f"solve_disc 3x3: {time.perf_counter() - t0:.1f} s (incl. compile)")
    sp = S.make_spiral_params(m=10)
    x = np.linspace(-100, 100, n_pix) * const.AU
    X, Y = np.meshgrid(x, x)
    fig, axes = plt.subplots(3, 3, figsize=(11, 10.5), constrained_layout=True)
    print(f"{'T_irr':>6} {'Mdot':>8} {'q':>6} {'R_edge[au]':>10} {'A_max':>6}")
    for i, t_irr in enumerate(T_IRRS):
        for j, mdot in enumerate(MDOTS):
            p = prof[i, j]
            sig = np.asarray(S.surface_density_map(p, jnp.asarray(X), jnp.asarray(Y), sp))
            ok = np.asarray(p.sigma) > 0
            r_edge = float(np.asarray(p.r)[ok][-1] / const.AU)
            amax = float(np.sqrt(np.max(np.asarray(p.alpha_grav))))
            print(f"{t_irr:6.0f} {mdot:8.0e} {float(mass_ratio(p)):6.3f} {r_edge:10.1f} {min(amax, 1):6.3f}")
            ax = axes[i, j]
            with np.errstate(divide="ignore"):
                im = ax.imshow(np.log10(np.where(sig > 0, sig, np.nan)), origin="lower",
                               extent=[-100, 100, -100, 100], cmap="inferno", vmin=-1, vmax=4)
            ax.set_title(rf"$\dot M$ = {mdot:.0e} M$_\odot$/yr, $T_{{irr}}$ = {t_irr:.0f} K", fontsize=9)
            if i == 2:
                ax.set_xlabel("x [au]")
            if j == 0:
                ax.set_ylabel("y [au]")
    fig.colorbar(im, ax=axes, shrink=0.6, label=r"log$_{10}$ $\Sigma$ [g cm$^{-2}$]")
    out = ROOT / "figures" / "structure_sigma_maps.png"
    fig.savefig(out, dpi=110)
    print(f"wrote {out.relative_to(ROOT)} ({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
