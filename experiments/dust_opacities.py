"""kappa_abs(lambda) of the shipped D03 astrosilicate Mie table for several a_max (q = 3.5,
a_min = 0.1 um, per gram of dust), with the issue's reference values and the Planck / Rosseland
means; also times the JAX size-distribution opacity and its gradient in a_max.
Saves figures/dust_opacities.png.

    python3 experiments/dust_opacities.py
"""

import pathlib
import platform
import time

import matplotlib

matplotlib.use("Agg")
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

from sgdisc import constants as const
from sgdisc import dust as D

ROOT = pathlib.Path(__file__).resolve().parents[1]
UM = 1e-4
A_MAX_UM = (1.0, 10.0, 100.0, 1000.0, 1.0e4, 1.0e5)
REFS = [(1300.0, 1.0, 0.230), (1300.0, 1000.0, 2.645), (1300.0, 1.0e4, 1.226), (440.0, 1000.0, 8.48)]


def main():
    table = D.load_opacity_table()
    lam = table.lam_um
    print(f"table: {lam.size} wavelengths {lam[0]:g}-{lam[-1]:g} um, {table.a_walls.size - 1} size bins "
          f"{table.a_walls[0] * 1e4:g} um - {table.a_walls[-1]:g} cm, file "
          f"{D.OPACITY_TABLE_FILE.stat().st_size / 1024:.0f} KiB")
    print(f"\n{'lam [um]':>9} {'a_max [um]':>10} {'kabs':>8} {'ref':>7} {'rel':>8}")
    for l0, amax, ref in REFS:
        i = int(np.argmin(np.abs(lam - l0)))
        k = float(D.size_averaged_opacity(0.1 * UM, amax * UM, 3.5, table)[0][i])
        print(f"{l0:9.0f} {amax:10.0f} {k:8.4f} {ref:7.3f} {k / ref - 1:+8.4f}")

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.3), constrained_layout=True)
    T = jnp.geomspace(5.0, 3000.0, 60)
    print(f"\n{'a_max [um]':>10} {'kP(20K)':>9} {'kP(100K)':>9} {'kR(100K)':>9}  (cm^2/g dust; kR with ksca(1-g))")
    for amax in A_MAX_UM:
        kabs, ksca, g = D.size_averaged_opacity(0.1 * UM, amax * UM, 3.5, table)
        ax.loglog(lam, kabs, label=f"a_max = {amax:g} um")
        kp = D.planck_mean(lam, kabs, T)
        kr = D.rosseland_mean(lam, kabs + ksca * (1 - g), T)
        ax2.loglog(T, kp, color=ax.lines[-1].get_color())
        ax2.loglog(T, kr, color=ax.lines[-1].get_color(), ls="--")
        print(f"{amax:10g} {float(D.planck_mean(lam, kabs, 20.0)):9.3g} {float(D.planck_mean(lam, kabs, 100.0)):9.3g} "
              f"{float(D.rosseland_mean(lam, kabs + ksca * (1 - g), 100.0)):9.3g}")
    for ghz in (220, 345, 460, 680):
        ax.axvline(const.C_LIGHT / (ghz * 1e9) * 1e4, color="0.7", lw=0.7, ls=":")
    for l0, amax, ref in REFS:
        ax.plot(l0, ref, "kx")
    ax.set_xlabel(r"$\lambda$ [$\mu$m]")
    ax.set_ylabel(r"$\kappa_{abs}$ [cm$^2$ g$^{-1}$ of dust]")
    ax.set_title("D03 astrosilicate, q = 3.5, a_min = 0.1 um (x: issue refs; dotted: ALMA bands)", fontsize=9)
    ax.legend(fontsize=8)
    ax2.set_xlabel("T [K]")
    ax2.set_ylabel(r"$\kappa_P$ (solid), $\kappa_R$ (dashed) [cm$^2$ g$^{-1}$]")
    ax2.set_title("Planck and Rosseland means", fontsize=9)
    out = ROOT / "figures" / "dust_opacities.png"
    fig.savefig(out, dpi=110)

    # timing: kappa(1.3 mm) and d kappa / d a_max, jitted
    i13 = int(np.argmin(np.abs(lam - 1300.0)))
    f = jax.jit(lambda a: D._bin_opacities(jnp.stack([0.1 * UM, a]), 3.5, table)[0][0, i13])
    gf = jax.jit(jax.grad(lambda a: D._bin_opacities(jnp.stack([0.1 * UM, a]), 3.5, table)[0][0, i13]))
    w20 = jax.jit(lambda a: D._bin_opacities(D.size_bin_walls(0.1 * UM, a, 20), 3.5, table)[0])
    print(f"\nmachine: {platform.processor() or platform.machine()}, jax {jax.__version__}, {jax.devices()[0].platform}")
    print(f"{'kernel':>34} {'compile [ms]':>12} {'run [us]':>9}")
    for name, fn in (("kappa_abs(1.3mm; a_max)", f), ("d kappa_abs / d a_max", gf), ("20-bin kabs table (20 x 127)", w20)):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(0.1))
        tc = time.perf_counter() - t0
        n = 200
        t0 = time.perf_counter()
        for _ in range(n):
            r = fn(0.1)
        jax.block_until_ready(r)
        print(f"{name:>34} {tc * 1e3:12.1f} {(time.perf_counter() - t0) / n * 1e6:9.1f}")
    print(f"wrote {out.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
