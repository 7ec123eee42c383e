"""Face-on midplane maps of the Stokes number and of the grain fraction per size in the trapping
mode (after Hall 2018 thesis Figs. 7.5 and 7.7): a 100 au disc, Mdot = 3e-7 Msun/yr,
T_irr = 10 K, m = 10, 20 bins 0.1 um - 1 cm. Row 1: log10 St (Epstein, midplane); row 2: log10 of the
share F_i / sum_j F_j of the local dust in that bin. Saves figures/dust_stokes_maps.png.

    python3 experiments/dust_stokes_maps.py
"""

import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import jax.numpy as jnp

from sgdisc import constants as const
from sgdisc import dust as D
from sgdisc import structure as S
from sgdisc.disc import solve_disc

ROOT = pathlib.Path(__file__).resolve().parents[1]
SHOW = (5, 10, 15, 19)  # bins shown


def main(n_pix=241):
    p = solve_disc(3e-7, 100.0, t_irr=10.0, n_radii=256)
    sp = S.make_spiral_params(m=10)
    dp = D.make_dust_params(a_max=1.0e4, mode="trapping")
    model = S.build_disc_model(p, spiral=sp, dust=dp)  # for the global trapping rescaling
    scale = model.info["trapping_scale"]
    x = np.linspace(-100, 100, n_pix) * const.AU
    X, Y = np.meshgrid(x, x)
    R = np.hypot(X, Y)
    phi = np.mod(np.arctan2(Y, X), 2 * np.pi)
    md = S.midplane_dust(p, jnp.asarray(R), jnp.asarray(phi), sp, dp, scale=scale)
    inside = np.asarray(S.profile_at(p, jnp.asarray(R))["valid"])
    st = np.where(inside, np.asarray(md["st"]), np.nan)
    share = np.where(inside, np.asarray(md["fraction"]) / np.asarray(md["ratio"]), np.nan)
    a_um = model.a_centres * 1e4
    print(f"trapping rescaling s = {scale:.4f}; grid {model.grid.shape}; "
          f"Epstein-invalid dust mass fraction {model.info['epstein_invalid_mass_fraction']:.2e}")
    print(f"{'bin':>3} {'a [um]':>9} {'St min':>9} {'St max':>9} {'share max':>9}")
    for i in range(dp.n_dust):
        print(f"{i:3d} {a_um[i]:9.3g} {np.nanmin(st[i]):9.2e} {np.nanmax(st[i]):9.2e} {np.nanmax(share[i]):9.3f}")
    fig, axes = plt.subplots(2, len(SHOW), figsize=(3.2 * len(SHOW), 6.6), constrained_layout=True)
    for c, i in enumerate(SHOW):
        im0 = axes[0, c].imshow(np.log10(st[i]), origin="lower", extent=[-100, 100, -100, 100],
                                cmap="coolwarm", vmin=-4, vmax=4)
        axes[0, c].set_title(f"a = {a_um[i]:.3g} um: log St", fontsize=9)
        im1 = axes[1, c].imshow(np.log10(share[i]), origin="lower", extent=[-100, 100, -100, 100],
                                cmap="viridis", vmin=-4, vmax=0)
        axes[1, c].set_title(f"a = {a_um[i]:.3g} um: log share of dust", fontsize=9)
        axes[1, c].set_xlabel("x [au]")
    axes[0, 0].set_ylabel("y [au]")
    axes[1, 0].set_ylabel("y [au]")
    fig.colorbar(im0, ax=axes[0], shrink=0.8, label=r"log$_{10}$ St")
    fig.colorbar(im1, ax=axes[1], shrink=0.8, label=r"log$_{10}$ $F_i / (\Sigma_d/\Sigma_g)$")
    out = ROOT / "figures" / "dust_stokes_maps.png"
    fig.savefig(out, dpi=100)
    print(f"wrote {out.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
