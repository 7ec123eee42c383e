"""Minimum irradiation temperature that halts fragmentation over (Mdot, R_out) (Hall et al. 2016 Fig. 6.5).
Saves figures/disc_min_tirr_map.png.

    python3 experiments/disc_min_tirr_map.py [--n 40]
"""

import argparse
import os
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import sgdisc  # noqa: E402

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "figures", "disc_min_tirr_map.png")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=40, help="grid points per axis")
    n = ap.parse_args().n
    mdot = np.logspace(-9, -5, n)
    r_out = np.logspace(1, np.log10(400), n)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), sharey=True)
    for ax, preset in zip(axes, ("hall2016", "physical")):
        t0 = time.perf_counter()
        t_min, status = sgdisc.min_t_irr_to_stop_fragmentation(mdot[:, None], r_out[None, :], preset=preset,
                                                               n_radii=128, n_iter=30)
        dt = time.perf_counter() - t0
        shown = np.where(status == 0, t_min, np.nan)
        cs = ax.pcolormesh(r_out, mdot, shown, cmap="magma", shading="nearest", vmin=0, vmax=np.nanpercentile(shown, 98))
        cl = ax.contour(r_out, mdot, np.nan_to_num(shown, nan=0.0), levels=[5, 10, 20, 30, 50], colors="c", linewidths=0.8)
        ax.clabel(cl, fmt="%g K", fontsize=7)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("R_out [au]")
        ax.set_title(f"{preset} preset", fontsize=9)
        print(f"{preset:9s}: {n}x{n} map in {dt:.1f} s; median T_irr,min over fragmenting discs "
              f"{np.nanmedian(shown):.1f} K; still fragmenting at 1000 K: {int(np.sum(status == 2))}")
    axes[0].set_ylabel("Ṁ [M☉/yr]")
    fig.colorbar(cs, ax=axes, label="T_irr,min [K]", shrink=0.9)
    fig.suptitle("Minimum irradiation temperature that halts fragmentation (1 M☉, r_in = 1 au; "
                 "blank: no fragmentation at T_irr = 0)", fontsize=9)
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    fig.savefig(OUT, dpi=120, bbox_inches="tight")
    print("saved", os.path.relpath(OUT))


if __name__ == "__main__":
    main()
