"""The paper's verdicts as a regression table, and Hall et al. (2016) Fig. 6.8 remade.

Runs `sgdisc run` (fidelity auto: semi-analytic temperatures, observe's auto mode, which picks the
interferometer mode for these resolved discs; the blind spiral search on, [detect] n_null = 200,
n_real = 100 unless --n-null / --n-real cut them) for the Fig. 6.8 discs (R = 100 au, m = 10,
well-mixed dust, a_max = 2 mm, C40-8, 1 h):
  * Mdot = 2.8e-7, 1e-7, 5e-8 Msun/yr at 140 pc, 220 and 680 GHz;
  * Mdot = 2.8e-7 at 50 pc, 220 GHz;
  * (--trapping) Mdot = 5e-8 at 140 pc, 220 GHz, with Stokes trapping.
Prints, beside the paper's verdict, the oracle upper bound (S/N_spiral, p(detected) from the stored
calibration, the arm check on the noisy image: docs/detect.md sections 1-3) and the blind search's
verdict, the one an observer could claim (statistic, false-alarm probability, detected, p_detected,
best m / pitch: section 5); writes figures/detect_fig6_8.png (observed images, 3 sigma contours,
both verdicts in each panel title) and figures/detect_paper_verdicts.json. The runs are the same
configs as detect_paper_figures.py's (140 pc both bands, 140 pc 220 GHz trapped), so one --runs
folder serves both scripts.

    python3 experiments/detect_paper_verdicts.py [--trapping] [--runs DIR] [--n-null N] [--n-real N]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import numpy as np

from detect_paper_figures import (BANDS, BLIND_NOTE, TABLE_HDR, _tag, add_run_args, blind_row, blind_short,
                                  detect_overrides, panel_title, paper_verdict, run_scene, runs_dir, scene_doc,
                                  table_cells)

from sgdisc import pipeline
from sgdisc.observe import read_image

ROOT = pathlib.Path(__file__).resolve().parents[1]
MDOTS = (2.8e-7, 1e-7, 5e-8)


def one(mdot, dpc, freqs, trapping, fidelity, tmp, detect, walls, loose=False):
    """One paper disc through pipeline.run (or read back from a kept --runs folder)."""
    tag = _tag(mdot, dpc, freqs, trapping)
    out = pathlib.Path(tmp) / tag
    s, info = run_scene(scene_doc(mdot, dpc, freqs, trapping, fidelity, detect), out, loose)
    imgs = {}
    for k in s["observations"]:
        img, h = read_image(out / f"obs_{k}.fits")
        imgs[k] = (img, abs(h["CDELT1"]) * 3600.0)
    walls[tag] = {**info, "timings_s": s["timings_s"]}
    print(f"  {tag}: {info['wall_s']:.0f} s{' (read back from --runs)' if info['reused'] else ''}", flush=True)
    return s, imgs


def _p(row):
    p = row["p_detect_spiral"]
    return "-" if p is None else f"{p:.2f}"


def _b(row):
    """The blind verdict of a table row, short, with its statistic."""
    st = row["blind_statistic"]
    return blind_short(row["blind"]).replace("blind: ", "") + ("" if st is None else f", statistic {st:.3g}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trapping", action="store_true")
    ap.add_argument("--fidelity", choices=pipeline.FIDELITIES, default="auto")
    add_run_args(ap)
    args = ap.parse_args()
    detect = detect_overrides(args)
    rows, panels, walls = [], {}, {}
    t_all = time.time()
    with runs_dir(args.runs) as tmp:
        for mdot in MDOTS:
            s, imgs = one(mdot, 140.0, BANDS, False, args.fidelity, tmp, detect, walls, args.reuse_any_blind_size)
            for k, o in s["observations"].items():
                rows.append((f"{mdot:.2g}", "140", k, "mixed", o))
                panels[(mdot, k)] = (imgs[k], o)
        s, _ = one(2.8e-7, 50.0, (220.0,), False, args.fidelity, tmp, detect, walls, args.reuse_any_blind_size)
        rows.append(("2.8e-07", "50", "220GHz", "mixed", s["observations"]["220GHz"]))
        if args.trapping:
            s, _ = one(5e-8, 140.0, (220.0,), True, args.fidelity, tmp, detect, walls, args.reuse_any_blind_size)
            rows.append(("5e-08", "140", "220GHz", "trapping", s["observations"]["220GHz"]))
    t_total = time.time() - t_all
    print(f"{'Mdot':>8s} {'d/pc':>5s} {'band':>7s} {'dust':>8s} {'mode':>4s} {'rms/uJy':>7s} {'peak/s':>6s} "
          f"{'paper':>17s} " + TABLE_HDR)
    table = []
    for mdot, d, band, dust, o in rows:
        pv = paper_verdict(float(mdot), float(d), band, "trapped" if dust == "trapping" else dust)
        print(f"{mdot:>8s} {d:>5s} {band:>7s} {dust:>8s} {o['mode']:>4s} {o['rms_jy_beam'] * 1e6:7.3g} "
              f"{o['peak_snr']:6.3g} {pv:>17s} " + table_cells(o))
        table.append({"mdot": mdot, "distance_pc": d, "band": band, "dust": dust, "paper_verdict": pv, **{k: o[k] for k in (
            "mode", "rms_jy_beam", "peak_snr", "snr_spiral", "p_detect_spiral", "spiral_check_noisy",
            "flux_model_jy", "flux_recovered_jy", "beam_arcsec", "blind")}, **blind_row(o)})
    get = {(r["mdot"], r["distance_pc"], r["band"], r["dust"]): r for r in table}
    verdicts = []
    print("\nPaper verdicts (Hall et al. 2016 / Hall 2018) vs sgdisc (oracle = upper bound; blind = what an "
          "observer could claim):")
    for mdot in MDOTS:
        a, b = get[(f"{mdot:.2g}", "140", "220GHz", "mixed")], get[(f"{mdot:.2g}", "140", "680GHz", "mixed")]
        ok = b["snr_spiral"] > a["snr_spiral"]
        bok = bool(b["blind_detected"] and (not a["blind_detected"] or
                                            (b["blind_p_detected"] or 0) > (a["blind_p_detected"] or 0)))
        part = bool(b["blind_detected"])
        st = "agrees" if bok else ("partly agrees (680 GHz detected, but not more than 220)" if part else "DISAGREES")
        print(f"  Mdot {mdot:.2g}, 140 pc: paper 'more detectable at 680 than 220 GHz'\n"
              f"    oracle: S/N_spiral {b['snr_spiral']:.3g} (680) vs {a['snr_spiral']:.3g} (220), p "
              f"{_p(b)} vs {_p(a)} -> {'agrees' if ok else 'DISAGREES'}\n"
              f"    blind:  680 GHz {_b(b)}; 220 GHz {_b(a)} -> {st}")
        verdicts.append({"paper": f"Hall et al. 2016: at 140 pc the {mdot:.2g} disc's spirals are more detectable at "
                                  "680 than at 220 GHz", "oracle_agrees": ok, "blind_agrees": bok, "blind_partly": part,
                         "oracle": f"S/N {b['snr_spiral']:.3g} (680) vs {a['snr_spiral']:.3g} (220)",
                         "blind": f"680 GHz {_b(b)}; 220 GHz {_b(a)}"})
    c = get[("2.8e-07", "50", "220GHz", "mixed")]
    print(f"  Mdot 2.8e-7, 50 pc, 220 GHz: paper 'detectable'\n    oracle: S/N_spiral {c['snr_spiral']:.3g}, "
          f"p = {_p(c)}, arm check {'yes' if c['spiral_check_noisy']['detected'] else 'no'}\n"
          f"    blind:  {_b(c)} -> {'agrees' if c['blind_detected'] else 'DISAGREES'}")
    verdicts.append({"paper": "Hall et al. 2016: at 50 pc the 2.8e-7 disc's spirals are detectable at 220 GHz",
                     "oracle_agrees": bool((c["p_detect_spiral"] or 0) >= 0.5 or c["spiral_check_noisy"]["detected"]),
                     "blind_agrees": bool(c["blind_detected"]), "blind": _b(c)})
    if args.trapping:
        m, t = get[("5e-08", "140", "220GHz", "mixed")], get[("5e-08", "140", "220GHz", "trapping")]
        det = lambda r: bool((r["p_detect_spiral"] or 0) >= 0.5 or r["spiral_check_noisy"]["detected"])  # noqa: E731
        od = det(t) and not det(m)
        tm = t["blind_detected"] and not m["blind_detected"]
        st = "agrees" if tm else ("DISAGREES: the mixed disc is detected too" if m["blind_detected"] and
                                  t["blind_detected"] else "DISAGREES")
        print(f"  Mdot 5e-8, 140 pc, 220 GHz: paper (Hall 2018) 'trapping makes it detectable'\n"
              f"    oracle: mixed S/N {m['snr_spiral']:.3g} p {_p(m)}, trapped S/N "
              f"{t['snr_spiral']:.3g} p {_p(t)} -> {'agrees' if od else 'DISAGREES'}\n"
              f"    blind:  mixed {_b(m)}; trapped {_b(t)} -> {st}")
        verdicts.append({"paper": "Hall 2018: Stokes trapping makes the 5e-8 disc's spirals detectable at 220 GHz",
                         "oracle_agrees": od, "blind_agrees": bool(tm),
                         "blind_partly": bool(t["blind_detected"]),
                         "blind": f"mixed {_b(m)}; trapped {_b(t)}"})
    print(f"\nwall time: {sum(w['wall_s'] for w in walls.values()):.0f} s summed over the {len(walls)} runs "
          f"({sum(w['reused'] for w in walls.values())} read back from --runs); this invocation {t_total:.0f} s")
    doc = {"fidelity": args.fidelity, "blind_overrides": detect or None,  # [detect] n_null / n_real if cut
           "table": table, "verdicts": verdicts, "runs": walls, "total_wall_s": t_total}
    (ROOT / "figures" / "detect_paper_verdicts.json").write_text(
        json.dumps(doc, indent=1, default=pipeline._json_default))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 3, figsize=(13, 8.4))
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
            a.set_title(panel_title(f"Mdot {mdot:.2g}, {band}", o), fontsize=7)
    fig.suptitle("Hall et al. (2016) Fig. 6.8 remade: R = 100 au, m = 10, 140 pc, C40-8 1 h "
                 "(contours 3σ multiples)\n" + BLIND_NOTE, fontsize=9)
    fig.tight_layout()
    fig.savefig(ROOT / "figures" / "detect_fig6_8.png", dpi=110)
    print("wrote figures/detect_fig6_8.png, figures/detect_paper_verdicts.json")


if __name__ == "__main__":
    main()
