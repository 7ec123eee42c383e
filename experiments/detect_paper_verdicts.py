"""The paper's verdicts as a regression table, and Hall et al. (2016) Fig. 6.8 remade.

Runs `sgdisc run` (fidelity auto: semi-analytic temperatures, observe's auto mode, which picks the
interferometer mode for these resolved discs) for the Fig. 6.8 discs (R = 100 au, m = 10,
well-mixed dust, a_max = 2 mm, C40-8, 1 h):
  * Mdot = 2.8e-7, 1e-7, 5e-8 Msun/yr at 140 pc, 220 and 680 GHz;
  * Mdot = 2.8e-7 at 50 pc, 220 GHz;
  * (--trapping) Mdot = 5e-8 at 140 pc, 220 GHz, with Stokes trapping.
Prints S/N_spiral, p(detected) from the stored calibration, the arm check on the noisy image, and
the paper's verdict beside ours; writes figures/detect_fig6_8.png (observed images, 3 sigma
contours) and figures/detect_paper_verdicts.json.

    python3 experiments/detect_paper_verdicts.py [--trapping]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile
import time

import numpy as np

from sgdisc import pipeline
from sgdisc.observe import read_image

ROOT = pathlib.Path(__file__).resolve().parents[1]
MDOTS = (2.8e-7, 1e-7, 5e-8)


def one(cfg_doc, tmp, tag):
    cfg = pipeline.validate_config(cfg_doc)
    out = pathlib.Path(tmp) / tag
    t0 = time.time()
    s = pipeline.run(cfg, out_dir=out, previews=False, log=None)
    imgs = {}
    for k in s["observations"]:
        img, h = read_image(out / f"obs_{k}.fits")
        imgs[k] = (img, abs(h["CDELT1"]) * 3600.0)
    print(f"  {tag}: {time.time() - t0:.0f} s", flush=True)
    return s, imgs


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trapping", action="store_true")
    args = ap.parse_args()
    rows, panels = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for mdot in MDOTS:
            s, imgs = one({"disc": {"mdot_msun_yr": mdot}}, tmp, f"mdot{mdot:.2g}_140pc")
            for k, o in s["observations"].items():
                rows.append((f"{mdot:.2g}", "140", k, "mixed", o))
                panels[(mdot, k)] = (imgs[k], o)
        s, _ = one({"disc": {"mdot_msun_yr": 2.8e-7}, "scene": {"distance_pc": 50.0, "freq_ghz": [220.0]}}, tmp,
                   "mdot2.8e-07_50pc")
        rows.append(("2.8e-07", "50", "220GHz", "mixed", s["observations"]["220GHz"]))
        if args.trapping:
            s, _ = one({"disc": {"mdot_msun_yr": 5e-8}, "scene": {"freq_ghz": [220.0]}, "dust": {"trapping": True}},
                       tmp, "mdot5e-08_trap")
            rows.append(("5e-08", "140", "220GHz", "trapping", s["observations"]["220GHz"]))
    hdr = (f"{'Mdot':>8s} {'d/pc':>5s} {'band':>7s} {'dust':>8s} {'mode':>4s} {'rms/uJy':>8s} {'peak/s':>7s} "
           f"{'S/N_sp':>7s} {'p_det':>6s} {'arm chk':>7s} {'frac':>5s}")
    print(hdr)
    table = []
    for mdot, d, band, dust, o in rows:
        p = o["p_detect_spiral"]
        print(f"{mdot:>8s} {d:>5s} {band:>7s} {dust:>8s} {o['mode']:>4s} {o['rms_jy_beam'] * 1e6:8.3g} "
              f"{o['peak_snr']:7.3g} {o['snr_spiral']:7.3g} {('-' if p is None else f'{p:.2f}'):>6s} "
              f"{('yes' if o['spiral_check_noisy']['detected'] else 'no'):>7s} {o['spiral_check_noisy']['fraction']:5.2f}")
        table.append({"mdot": mdot, "distance_pc": d, "band": band, "dust": dust, **{k: o[k] for k in (
            "mode", "rms_jy_beam", "peak_snr", "snr_spiral", "p_detect_spiral", "spiral_check_noisy",
            "flux_model_jy", "flux_recovered_jy", "beam_arcsec")}})
    get = {(r["mdot"], r["distance_pc"], r["band"], r["dust"]): r for r in table}
    print("\nPaper verdicts (Hall et al. 2016 / Hall 2018) vs sgdisc:")
    for mdot in MDOTS:
        a, b = get[(f"{mdot:.2g}", "140", "220GHz", "mixed")], get[(f"{mdot:.2g}", "140", "680GHz", "mixed")]
        ok = b["snr_spiral"] > a["snr_spiral"]
        print(f"  Mdot {mdot:.2g}, 140 pc: paper 'more detectable at 680 than 220 GHz'; sgdisc S/N_spiral "
              f"{b['snr_spiral']:.3g} (680) vs {a['snr_spiral']:.3g} (220) -> {'agrees' if ok else 'DISAGREES'}")
    c = get[("2.8e-07", "50", "220GHz", "mixed")]
    print(f"  Mdot 2.8e-7, 50 pc, 220 GHz: paper 'detectable'; sgdisc S/N_spiral {c['snr_spiral']:.3g}, "
          f"p = {c['p_detect_spiral']}, arm check {'yes' if c['spiral_check_noisy']['detected'] else 'no'}")
    (ROOT / "figures" / "detect_paper_verdicts.json").write_text(json.dumps(table, indent=1))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 3, figsize=(12, 7.6))
    for col, mdot in enumerate(MDOTS):
        for row, band in enumerate(("220GHz", "680GHz")):
            (img, pix), o = panels[(mdot, band)]
            n = img.shape[0]
            h = n * pix / 2
            a = ax[row, col]
            a.imshow(img * 1e3, origin="lower", extent=(h, -h, -h, h), cmap="inferno")
            rms = o["rms_jy_beam"]
            lev = pipeline._contour_levels(float(img.max()), rms)
            if lev:
                a.contour(img * 1e3, levels=np.array(lev) * 1e3, colors="w", linewidths=0.4, origin="lower",
                          extent=(h, -h, -h, h))
            a.set_xlim(0.9, -0.9)
            a.set_ylim(-0.9, 0.9)
            a.set_title(f"Mdot {mdot:.2g}, {band}: S/N$_{{sp}}$ {o['snr_spiral']:.3g}, peak/σ {o['peak_snr']:.3g}",
                        fontsize=8)
    fig.suptitle("Hall et al. (2016) Fig. 6.8 remade: R = 100 au, m = 10, 140 pc, C40-8 1 h "
                 "(contours 3σ multiples)", fontsize=10)
    fig.tight_layout()
    fig.savefig(ROOT / "figures" / "detect_fig6_8.png", dpi=110)
    print("wrote figures/detect_fig6_8.png, figures/detect_paper_verdicts.json")


if __name__ == "__main__":
    main()
