"""Is the other code's data converged in packets? (issue 16; docs/fit.md, "Case G".) Two packs
of the same disc, grid, dust and scene that differ only in Hyperion's Monte Carlo sampling
(default: cases F, E, D, A and C against their remakes G, H, I, J and K: 4x the original's packets
per Lucy iteration, 2 iterations started from the original's temperatures), compared as the fit sees them:

  sky      azimuthal-mean I(R) of the sky models (sky.fits, before CASA) and their fluxes
  T        Hyperion's T(r, theta) (temperature.npz): midplane and mass-weighted column per radius
  full     sgdisc's full model at the truth (experiments/othercode_bias.json, "full_truth", made on
           the first case): its I(R) over each pack's, i.e. the brightness error the fit carries

    python3 experiments/othercode_packets.py [--pairs F:G E:H D:I A:J C:K]

Prints the tables, writes experiments/othercode_packets.json and figures/othercode_packets.png.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
DATA = ROOT / "tests" / "data" / "othercode"
OUT = ROOT / "experiments" / "othercode_packets.json"
FIG = ROOT / "figures" / "othercode_packets.png"
ANNULI_AU = (0.0, 1.5, 3.0, 6.0, 12.0, 24.0, 48.0, 72.0)


def _sky(case):
    from astropy.io import fits

    with fits.open(DATA / f"case_{case}" / "sky.fits") as h:
        img = h[0].data[0, 0].astype(float)
        pix_au = abs(h[0].header["CDELT1"]) * 3600.0 * json.loads((DATA / f"case_{case}" / "truth.json").read_text())["dpc"]
    return img, pix_au


def compare(cases) -> dict:
    from othercode_bias import radial_profile

    a, b = cases
    ta, tb = (json.loads((DATA / f"case_{c}" / "truth.json").read_text()) for c in cases)
    for k in ("mdot_msun_yr", "r_out_au", "m", "preset", "freq_ghz", "dpc", "grid"):
        if ta[k] != tb[k]:
            raise ValueError(f"cases {a} and {b} differ in {k}: not the same disc and scene")
    (ia, pa), (ib, pb) = _sky(a), _sky(b)
    if ia.shape != ib.shape or not np.isclose(pa, pb):
        raise ValueError("the sky models have other pixel grids")
    r_fine = np.geomspace(1.0, 1.2 * ta["r_out_au"], 41)
    prof_a, prof_b = radial_profile(ia, pa, r_fine), radial_profile(ib, pb, r_fine)
    ann_a, ann_b = radial_profile(ia, pa, np.array(ANNULI_AU)), radial_profile(ib, pb, np.array(ANNULI_AU))
    za, zb = (np.load(DATA / f"case_{c}" / "temperature.npz") for c in cases)
    out = dict(cases=list(cases), flux_jy={a: float(ia.sum()), b: float(ib.sum())},
               hyperion={c: {k: t["hyperion"].get(k) for k in ("n_photons_per_iteration", "n_lucy_iterations_run",
                                                          "last_two_iterations", "n_cells_unreached_filled",
                                                          "n_cells_with_dust", "n_packets_killed_max_interactions",
                                                          "t_mc_s")}
                         for c, t in ((a, ta), (b, tb))},
               r_fine_au=np.sqrt(r_fine[1:] * r_fine[:-1]).tolist(), sky_ratio_fine=(prof_b / prof_a).tolist(),
               annuli_au=list(ANNULI_AU), sky_ratio_annuli=(ann_b / ann_a).tolist(),
               t_r_au=za["r_au"].tolist(), t_midplane_ratio=(zb["t_midplane_k"] / za["t_midplane_k"]).tolist(),
               t_column_ratio=(zb["t_mass_weighted_k"] / za["t_mass_weighted_k"]).tolist(),
               t_midplane_k={a: za["t_midplane_k"].tolist(), b: zb["t_midplane_k"].tolist()})
    bias = ROOT / "experiments" / "othercode_bias.json"
    if bias.exists() and a in json.loads(bias.read_text()):
        rb = json.loads(bias.read_text())[a]
        r_b = np.array(rb["r_au"])
        full = np.array(rb["profiles"]["full_truth"])
        hyp_a = np.array(rb["profiles"]["hyperion"])
        # othercode_bias's annuli (its run_case: 0, then 28 log edges from 1.5 au to 1.2 R_out)
        edges = np.concatenate([[0.0], np.geomspace(1.5, 1.2 * ta["r_out_au"], 28)])
        pa_b = radial_profile(ia, pa, edges)
        pb_b = radial_profile(ib, pb, edges)
        inner = r_b < ta["r_out_au"]  # beyond the edge the data are ~0
        r_b, full, hyp_a, pa_b, pb_b = (x[inner] for x in (r_b, full, hyp_a, pa_b, pb_b))
        out.update(full_r_au=r_b.tolist(), full_over_a=(full / pa_b).tolist(), full_over_b=(full / pb_b).tolist(),
                   full_check_a=float(np.nanmax(np.abs(pa_b / hyp_a - 1.0))))
    return out


def report(r) -> None:
    a, b = r["cases"]
    print(f"== {a} -> {b}: flux [Jy] {a} {r['flux_jy'][a]:.4f}, {b} {r['flux_jy'][b]:.4f} "
          f"(ratio {r['flux_jy'][b] / r['flux_jy'][a]:.4f})")
    for c in (a, b):
        h = r["hyperion"][c]
        lt = h["last_two_iterations"] or {}
        print(f"  {c}: {h['n_photons_per_iteration']:.2g} packets x {h['n_lucy_iterations_run'] or 'n/a'} iterations, "
              f"{h['n_cells_unreached_filled']} of {h['n_cells_with_dust']} dusty cells unreached, "
              f"last-two-iteration |dT|/T median {lt.get('median_abs_rel_change', float('nan')):.3f} "
              f"p90 {lt.get('p90_abs_rel_change', float('nan')):.3f}, MC {h['t_mc_s']:.0f} s")
    print(f"sky I(R) {b} / {a} in annuli [au]:")
    e = r["annuli_au"]
    for i, q in enumerate(r["sky_ratio_annuli"]):
        print(f"  {e[i]:5.1f}-{e[i + 1]:5.1f}: {q:.3f}")
    print(f"T {b} / {a} (Hyperion's azimuthal means):")
    tr = np.array(r["t_r_au"])
    for rr in (2, 3, 5, 10, 20, 40, 60):
        i = int(np.argmin(np.abs(tr - rr)))
        print(f"  {tr[i]:5.1f} au: midplane {r['t_midplane_ratio'][i]:.3f} ({r['t_midplane_k'][a][i]:.1f} -> "
              f"{r['t_midplane_k'][b][i]:.1f} K), column {r['t_column_ratio'][i]:.3f}")
    if "full_r_au" in r:
        print(f"sgdisc's full model at the truth over each pack's I(R) (pack {a} vs othercode_bias: "
              f"{r['full_check_a']:.1e}):")
        for R, fa, fb in zip(r["full_r_au"], r["full_over_a"], r["full_over_b"]):
            print(f"  {R:6.2f} au: full/{a} {fa:.3f}   full/{b} {fb:.3f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", nargs="+", default=["F:G", "E:H", "D:I", "A:J", "C:K"], help="original:remake")
    res = {}
    for pair in ap.parse_args(argv).pairs:
        r = compare(pair.split(":"))
        report(r)
        res[pair] = r
    OUT.write_text(json.dumps(res, indent=1))
    plot(res)


def plot(res):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(res), 2, figsize=(10, 3.6 * len(res)), squeeze=False)
    for row, r in zip(axes, res.values()):
        a, b = r["cases"]
        ax = row[0]
        ax.semilogx(r["r_fine_au"], r["sky_ratio_fine"], label=f"sky I(R): {b} / {a}")
        ax.semilogx(r["t_r_au"], r["t_midplane_ratio"], label=f"T midplane: {b} / {a}")
        ax.semilogx(r["t_r_au"], r["t_column_ratio"], label=f"T mass-weighted: {b} / {a}")
        ax.axhline(1, color="k", lw=0.6)
        ax.set_xlabel("R [au]")
        ax.set_ylabel("ratio")
        ax.set_title(f"Hyperion, 4x the packets ({b}) over the original ({a})", fontsize=9)
        ax.legend(fontsize=7)
        ax = row[1]
        if "full_r_au" in r:
            ax.semilogx(r["full_r_au"], r["full_over_a"], "o-", label=f"full model / {a}")
            ax.semilogx(r["full_r_au"], r["full_over_b"], "s-", label=f"full model / {b}")
            ax.axhline(1, color="k", lw=0.6)
            ax.set_ylim(0.7, 1.4)
            ax.legend(fontsize=7)
        ax.set_xlabel("R [au]")
        ax.set_ylabel("I_sgdisc full (truth) / I_Hyperion")
        ax.set_title(f"the brightness error the fit carries ({r['hyperion'][a]['n_photons_per_iteration']:.0e} -> "
                     f"{r['hyperion'][b]['n_photons_per_iteration']:.1e} packets)", fontsize=9)
    fig.tight_layout()
    fig.savefig(FIG, dpi=110)
    print(f"wrote {OUT} and {FIG}")


if __name__ == "__main__":
    main()
