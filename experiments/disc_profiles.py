"""Radial profiles of Sigma, T, tau, beta and alpha for a few Mdot, both presets (R = 100 au).
Saves figures/disc_profiles.png.

    python3 experiments/disc_profiles.py
"""

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import sgdisc  # noqa: E402
from sgdisc import constants as c  # noqa: E402

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "figures", "disc_profiles.png")
MDOTS = (5e-8, 1e-7, 2.8e-7)


def main():
    fields = [("sigma", "Σ [g cm⁻²]"), ("temperature", "T [K]"), ("tau", "τ"), ("beta", "β = t_cool Ω"),
              ("alpha", "α (total)")]
    fig, axes = plt.subplots(1, len(fields), figsize=(17, 3.6))
    for preset, ls in (("hall2016", "--"), ("physical", "-")):
        prof = sgdisc.solve_disc(np.asarray(MDOTS), 100.0, preset=preset)
        q = np.asarray(sgdisc.mass_ratio(prof))
        for k, mdot in enumerate(MDOTS):
            r = np.asarray(prof.r[k]) / c.AU
            for ax, (name, label) in zip(axes, fields):
                ax.loglog(r, np.asarray(getattr(prof, name)[k]), ls, color=f"C{k}",
                          label=f"{preset}, Ṁ={mdot:.2g}, q={q[k]:.2f}" if name == "sigma" else None)
                ax.set_xlabel("r [au]")
                ax.set_ylabel(label)
    axes[-1].axhline(0.1, color="k", lw=0.7, ls=":")
    axes[0].legend(fontsize=6)
    fig.suptitle("Steady Q = 2 discs, 1 M☉, R = 100 au (dashed: hall2016, solid: physical)", fontsize=10)
    fig.tight_layout()
    fig.savefig(OUT, dpi=110)
    print("saved", os.path.relpath(OUT))


if __name__ == "__main__":
    main()
