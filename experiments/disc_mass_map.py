"""Disc-to-star mass ratio q over (Mdot, R_out) with the fragmentation boundary (Hall et al. 2016 Fig. 6.2),
for the hall2016 and physical presets. Saves figures/disc_mass_map.png.

    python3 experiments/disc_mass_map.py [--n 48]
"""

import argparse
import os
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import sgdisc  # noqa: E402

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "figures", "disc_mass_map.png")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=48, help="grid points per axis")
    n = ap.parse_args().n
    mdot = np.logspace(-9, -5, n)
    r_out = np.logspace(1, np.log10(400), n)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), sharey=True)
    for ax, preset in zip(axes, ("hall2016", "physical")):
        t0 = time.perf_counter()
        prof = sgdisc.solve_disc(mdot[:, None], r_out[None, :], preset=preset)
        q = np.asarray(sgdisc.mass_ratio(prof))
        frag = np.asarray(sgdisc.fragments(prof))
        no_root = np.any(np.asarray(prof.status) == sgdisc.disc.STATUS_NO_ROOT, axis=-1)
        m_max, status = sgdisc.max_mdot(r_out, preset=preset)
        dt = time.perf_counter() - t0
        cs = ax.contourf(r_out, mdot, np.log10(np.maximum(q, 1e-4)), levels=np.linspace(-3, 0, 13), cmap="viridis",
                         extend="both")
        cl = ax.contour(r_out, mdot, q, levels=[0.05, 0.1, 0.2, 0.3, 0.5], colors="w", linewidths=0.8)
        ax.clabel(cl, fmt="q=%.2g", fontsize=7)
        ax.contourf(r_out, mdot, frag.astype(float), levels=[0.5, 1.5], colors="none", hatches=["//"])
        if no_root.any():
            ax.contourf(r_out, mdot, no_root.astype(float), levels=[0.5, 1.5], colors="0.6")
            ax.plot([], [], "s", color="0.6", label="no Q = 2 solution above 1 K at some radii")
        ax.plot(r_out, np.where(status == 0, m_max, np.nan), "r-", lw=2, label="fragmentation boundary Ṁ_max(R)")
        ax.set_ylim(mdot[0], mdot[-1])
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("R_out [au]")
        ax.set_title(f"{preset} preset (hatched: fragments; q of the truncated disc)", fontsize=8)
        ax.legend(loc="lower right", fontsize=8)
        i100 = np.argmin(abs(r_out - 100))
        print(f"{preset:9s}: Mdot_max(R = {r_out[i100]:.0f} au) = {m_max[i100]:.3g} Msun/yr; "
              f"{n}x{n} map + boundary in {dt:.1f} s")
    axes[0].set_ylabel("Ṁ [M☉/yr]")
    fig.colorbar(cs, ax=axes, label="log10 q = log10(M_disc/M*)", shrink=0.9)
    fig.suptitle("Steady Q = 2 discs around 1 M☉, r_in = 1 au, T_irr = 0", fontsize=10)
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    fig.savefig(OUT, dpi=120, bbox_inches="tight")
    print("saved", os.path.relpath(OUT))


if __name__ == "__main__":
    main()
