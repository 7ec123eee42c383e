"""Spiral amplitude A(R) = <dSigma>/Sigma: the "realistic" alpha_grav^1/2 of the steady disc vs a
fixed beta = 6 (A = 6^-1/2 everywhere), as in Hall et al. 2016 Fig. 7 / thesis Fig. 6.7, for a
100 au disc at several Mdot (T_irr = 10 K). Saves figures/structure_spiral_amplitude.png.

    python3 experiments/structure_spiral_amplitude.py
"""

import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import jax.numpy as jnp

from sgdisc import constants as const
from sgdisc import structure as S
from sgdisc.disc import solve_disc

ROOT = pathlib.Path(__file__).resolve().parents[1]
MDOTS = (1e-7, 3e-7, 1e-6, 1e-5)


def main():
    prof = solve_disc(np.array(MDOTS), 100.0, t_irr=10.0, n_radii=256)
    R = jnp.geomspace(1.0, 100.0, 600) * const.AU
    fig, ax = plt.subplots(figsize=(6.4, 4.4), constrained_layout=True)
    print(f"{'Mdot':>8} {'A(10au)':>8} {'A(30au)':>8} {'A_beta(10au)':>12}")
    for k, mdot in enumerate(MDOTS):
        p = prof[k]
        loc = S.profile_at(p, R)
        A, clip = S.spiral_amplitude_at(loc, S.make_spiral_params(amplitude="alpha"))
        Ab, _ = S.spiral_amplitude_at(loc, S.make_spiral_params(amplitude="beta"))
        A = np.where(np.asarray(loc["valid"]), np.asarray(A), np.nan)
        line, = ax.plot(R / const.AU, A, label=rf"$\alpha_{{grav}}^{{1/2}}$, $\dot M$ = {mdot:.0e}")
        ax.plot(R / const.AU, np.where(np.asarray(loc["valid"]), np.asarray(Ab), np.nan), ls=":",
                color=line.get_color(), lw=1)
        i10, i30 = np.searchsorted(np.asarray(R), 10 * const.AU), np.searchsorted(np.asarray(R), 30 * const.AU)
        print(f"{mdot:8.0e} {A[i10]:8.3f} {A[i30]:8.3f} {float(Ab[i10]):12.3f}")
    ax.axhline(6.0**-0.5, color="k", ls="--", label=r"fixed $\beta$ = 6: $A = \beta^{-1/2}$")
    ax.set_xscale("log")
    ax.set_xlabel("R [au]")
    ax.set_ylabel(r"spiral amplitude $\langle\delta\Sigma\rangle/\Sigma$")
    ax.set_ylim(0, 0.5)
    ax.set_title(r"100 au disc, $T_{irr}$ = 10 K (dotted: $\beta^{-1/2}$ mode)", fontsize=10)
    ax.legend(fontsize=8)
    out = ROOT / "figures" / "structure_spiral_amplitude.png"
    fig.savefig(out, dpi=120)
    print(f"wrote {out.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
