"""auto vs max fidelity on a sample of scenes (docs/detect.md, "auto vs max").

For the Hall et al. (2016) Fig. 6.8 discs (R = 100 au, m = 10, well-mixed dust, C40-8 1 h, paper
PWV) at 140 pc (Mdot = 2.8e-7, 1e-7, 5e-8 Msun/yr; 220 and 680 GHz, one band per run) and the
2.8e-7 disc at 50 pc (220 GHz), ``pipeline.run`` is called with ``fidelity = "auto"`` and with
``fidelity = "max"`` (Monte Carlo on the 3D density, all dust sizes, finer grid, uv mode) and the
same noise seed. Compared per scene and band: the verdict (p(detected) >= 0.5 and the arm check
on the noisy image), the S/N_spiral ratio, peak/sigma, and the difference of the two noisy
restored images in units of the noise (rms and max of (I_auto - I_max)/sigma inside the disc;
the same seed gives the same noise realisation when both are in uv mode), and the wall time.

Results go to figures/fidelity_auto_vs_max.json after every scene (rerun with --resume to skip
finished scenes), the figure to figures/fidelity_auto_vs_max.png.

Each scene also runs the axisymmetric Monte Carlo reference (auto's choices with
``force={"temperature": "mcrt-2d"}``, the same packets; ``--no-2d`` skips it).

    python3 experiments/fidelity_auto_vs_max.py [--photons 20000] [--scenes 4] [--resume] [--no-2d]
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
OUT_JSON = ROOT / "figures" / "fidelity_auto_vs_max.json"
SCENES = [  # one band per run, so that max's grid (cells <= beam/3) is that band's
    ("mdot2.8e-7_140pc_220", {"disc": {"mdot_msun_yr": 2.8e-7}, "scene": {"freq_ghz": [220.0]}}),
    ("mdot1e-7_140pc_220", {"disc": {"mdot_msun_yr": 1e-7}, "scene": {"freq_ghz": [220.0]}}),
    ("mdot5e-8_140pc_220", {"disc": {"mdot_msun_yr": 5e-8}, "scene": {"freq_ghz": [220.0]}}),
    ("mdot2.8e-7_50pc_220", {"disc": {"mdot_msun_yr": 2.8e-7}, "scene": {"distance_pc": 50.0, "freq_ghz": [220.0]}}),
    ("mdot2.8e-7_140pc_680", {"disc": {"mdot_msun_yr": 2.8e-7}, "scene": {"freq_ghz": [680.0]}}),
    ("mdot1e-7_140pc_680", {"disc": {"mdot_msun_yr": 1e-7}, "scene": {"freq_ghz": [680.0]}}),
    ("mdot5e-8_140pc_680", {"disc": {"mdot_msun_yr": 5e-8}, "scene": {"freq_ghz": [680.0]}}),
]


def _run(doc, fidelity, photons, tmp, tag, force=None):
    d = json.loads(json.dumps(doc))
    d["fidelity"] = fidelity
    d.setdefault("rt", {})["n_photons"] = int(photons)
    cfg = pipeline.validate_config(d)
    out = pathlib.Path(tmp) / f"{tag}_{fidelity}{'_forced' if force else ''}"
    t0 = time.perf_counter()
    s = pipeline.run(cfg, out_dir=out, previews=False, log=None, force=force)
    wall = time.perf_counter() - t0
    imgs = {k: read_image(out / f"obs_{k}.fits")[0] for k in s["observations"]}
    return s, imgs, wall


def compare(tag, sa, ia, wa, sm, im, wm):
    rows = []
    r_edge = sa["disc"]["r_edge_au"] / sa["config"]["scene"]["distance_pc"]
    for band, oa in sa["observations"].items():
        om = sm["observations"][band]
        a, m = ia[band], im[band]
        row = {"scene": tag, "band": band, "mode_auto": oa["mode"], "mode_max": om["mode"],
               "snr_auto": oa["snr_spiral"], "snr_max": om["snr_spiral"],
               "snr_ratio": om["snr_spiral"] / oa["snr_spiral"] if oa["snr_spiral"] else None,
               "p_auto": oa["p_detect_spiral"], "p_max": om["p_detect_spiral"],
               "peak_snr_auto": oa["peak_snr"], "peak_snr_max": om["peak_snr"],
               "arm_auto": oa["spiral_check_noisy"]["detected"], "arm_max": om["spiral_check_noisy"]["detected"],
               "flux_auto_jy": oa["flux_model_jy"], "flux_max_jy": om["flux_model_jy"],
               "rms_auto": oa["rms_jy_beam"], "rms_max": om["rms_jy_beam"],
               "time_auto_s": wa, "time_max_s": wm,
               "snr_model_range_auto": oa.get("snr_spiral_model_range"), "verdict_robust_auto": oa.get("verdict_robust"),
               "mc_noise_sigma_max": sm["fidelity"]["choices"].get("n_photons", {}).get("mc_noise_over_sigma", {}).get(band),
               "snr_raw_max": om.get("snr_spiral_raw")}
        row["verdict_auto"] = bool((oa["p_detect_spiral"] or 0) >= 0.5)
        row["verdict_max"] = bool((om["p_detect_spiral"] or 0) >= 0.5)
        row["verdicts_agree"] = row["verdict_auto"] == row["verdict_max"] and row["arm_auto"] == row["arm_max"]
        if a.shape == m.shape:
            n = a.shape[0]
            pix = oa.get("pixel_arcsec") or sa["image"]["pixel_arcsec"]
            y, x = np.indices(a.shape)
            r = np.hypot(y - (n - 1) / 2, x - (n - 1) / 2) * pix
            inside = r <= r_edge
            dsig = (a - m) / oa["rms_jy_beam"]
            row["dimage_rms_sigma"] = float(np.sqrt(np.mean(dsig[inside] ** 2)))
            row["dimage_max_sigma"] = float(np.max(np.abs(dsig[inside])))
        else:
            row["dimage_rms_sigma"] = row["dimage_max_sigma"] = None
        rows.append(row)
    return rows


def rescore(rows):
    """p(detected), verdicts and verdict_robust recomputed from the stored S/N_spiral values with the
    calibration now stored (uv mode: these scenes are observed in uv mode; per-band tables), so
    the table follows a recalibration without rerunning the chains."""
    from sgdisc import detect

    cals = {m: detect.load_calibration(mode=m) for m in ("beam", "uv")}
    for r in rows:
        f = float(r["band"].replace("GHz", ""))
        for k in ("auto", "max", "2d"):
            if r.get(f"snr_{k}") is None:
                continue
            mode = r.get(f"mode_{k}", r.get("mode_auto", "uv"))
            r[f"p_{k}"] = float(cals[mode].probability(r[f"snr_{k}"], f))
            r[f"verdict_{k}"] = r[f"p_{k}"] >= 0.5
        rng = r.get("snr_model_range_auto")
        if rng:
            lo, hi = (float(cals[r["mode_auto"]].probability(x, f)) for x in rng)
            r["p_model_range_auto"] = [lo, hi]
            r["verdict_robust_auto"] = (lo >= 0.5) == (hi >= 0.5)
        r["verdicts_agree"] = r["verdict_auto"] == r["verdict_max"] and r["arm_auto"] == r["arm_max"]
    return rows


def figure(rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(14, 4.4))
    lab = [f"{r['scene']}\n{r['band']}" for r in rows]
    x = np.arange(len(rows))
    has2 = any(r.get("snr_2d") is not None for r in rows)
    w = 0.27 if has2 else 0.4
    ax[0].bar(x - w, [r["snr_auto"] for r in rows], w, label="auto")
    if has2:
        ax[0].bar(x, [r.get("snr_2d") or 0 for r in rows], w, label="mcrt-2d")
    ax[0].bar(x + w, [r["snr_max"] for r in rows], w, label="max")
    ax[0].set_yscale("log")
    ax[0].set_ylim(0.1, 3 * max(max(r["snr_auto"], r["snr_max"]) for r in rows))
    from sgdisc import detect

    cal = detect.load_calibration(mode="uv")
    ax[0].axhline(dict(cal.bands).get(220.0, cal).snr50, color="k", ls=":", lw=1,
                  label="S/N$_{50}$ (uv calibration, 220 GHz)")
    ax[0].set_ylabel("S/N$_{spiral}$")
    ax[0].legend(fontsize=8)
    ax[1].bar(x, [r["dimage_rms_sigma"] or 0 for r in rows], 0.4, label="rms")
    ax[1].bar(x + 0.4, [r["dimage_max_sigma"] or 0 for r in rows], 0.4, label="max")
    ax[1].axhline(0.2, color="r", ls="--", lw=1, label="0.2σ goal")
    ax[1].set_yscale("log")
    ax[1].set_ylabel("|I_auto − I_max| / σ inside the disc")
    ax[1].legend(fontsize=8)
    ax[2].bar(x - w, [r["time_auto_s"] for r in rows], w, label="auto")
    if has2:
        ax[2].bar(x, [r.get("time_2d_s") or 0 for r in rows], w, label="mcrt-2d")
    ax[2].bar(x + w, [r["time_max_s"] for r in rows], w, label="max")
    ax[2].set_ylabel("wall time per run [s]")
    ax[2].legend(fontsize=8)
    for a in ax:
        a.set_xticks(x)
        a.set_xticklabels(lab, fontsize=6, rotation=30)
    for i, r in enumerate(rows):
        ax[0].text(i, max(r["snr_auto"], r["snr_max"], 1e-3) * 1.2, "agree" if r["verdicts_agree"] else "DIFFER",
                   ha="center", fontsize=6, color="g" if r["verdicts_agree"] else "r")
    fig.suptitle("fidelity auto vs mcrt-2d vs max (pipeline.run, same seed): Fig. 6.8 discs, C40-8 1 h; max = mcrt-3d "
                 "hybrid (phi-averaged energy + 3D diffusion interior)", fontsize=10)
    fig.tight_layout()
    fig.savefig(ROOT / "figures" / "fidelity_auto_vs_max.png", dpi=110)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--photons", type=int, default=20000, help="MC packets of the max runs (rt.n_photons)")
    ap.add_argument("--scenes", type=int, default=len(SCENES))
    ap.add_argument("--resume", action="store_true", help="keep the scenes already in the JSON")
    ap.add_argument("--no-2d", dest="with_2d", action="store_false",
                    help="skip the mcrt-2d reference run (force temperature = mcrt-2d on auto's choices)")
    ap.add_argument("--only", default="", help="comma-separated scene tags to run (default: the first --scenes)")
    args = ap.parse_args()
    done = json.loads(OUT_JSON.read_text()) if (args.resume and OUT_JSON.exists()) else {"rows": [], "meta": {}}
    have = {r["scene"] for r in done["rows"]}
    done["meta"] = {"photons_max": args.photons}
    t_all = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        chosen = [sc for sc in SCENES if sc[0] in args.only.split(",")] if args.only else SCENES[:args.scenes]
        for tag, doc in chosen:
            if tag in have or tag in done.get("refused", {}):
                continue
            sa, ia, wa = _run(doc, "auto", args.photons, tmp, tag)
            print(f"{tag}: auto {wa:.0f} s", flush=True)
            s2 = w2 = None
            if args.with_2d:  # the axisymmetric Monte Carlo reference on auto's grid
                s2, _, w2 = _run(doc, "auto", args.photons, tmp, tag, force={"temperature": "mcrt-2d",
                                                                            "n_photons": args.photons})
                print(f"{tag}: mcrt-2d {w2:.0f} s", flush=True)
            try:
                sm, im, wm = _run(doc, "max", args.photons, tmp, tag)
            except ValueError as exc:  # a stage refused the max chain (e.g. the grid's cell limit)
                print(f"{tag}: max refused: {exc}", flush=True)
                done["refused"] = {**done.get("refused", {}), tag: str(exc)}
                OUT_JSON.write_text(json.dumps(done, indent=1, default=pipeline._json_default))
                continue
            print(f"{tag}: max {wm:.0f} s ({time.time() - t_all:.0f} s so far)", flush=True)
            rows = compare(tag, sa, ia, wa, sm, im, wm)
            for r in rows:
                if s2 is not None:
                    o2 = s2["observations"][r["band"]]
                    r.update(snr_2d=o2["snr_spiral"], p_2d=o2["p_detect_spiral"], flux_2d_jy=o2["flux_model_jy"],
                             arm_2d=o2["spiral_check_noisy"]["detected"], time_2d_s=w2,
                             verdict_2d=bool((o2["p_detect_spiral"] or 0) >= 0.5),
                             mc_noise_sigma_2d=s2["fidelity"]["choices"].get("n_photons", {}).get(
                                 "mc_noise_over_sigma", {}).get(r["band"]))
                r["choices_max"] = {k: v["value"] for k, v in sm["fidelity"]["choices"].items()}
                r["choices_auto"] = {k: v["value"] for k, v in sa["fidelity"]["choices"].items()}
            done["rows"] += rows
            OUT_JSON.write_text(json.dumps(done, indent=1, default=pipeline._json_default))
    rows = rescore(done["rows"])
    OUT_JSON.write_text(json.dumps(done, indent=1, default=pipeline._json_default))
    print(f"{'scene':<18s} {'band':>7s} {'S/N auto':>9s} {'S/N 2d':>8s} {'S/N max':>9s} {'ratio':>6s} {'p a/m':>9s} {'arm a/m':>8s} "
          f"{'dI rms/s':>8s} {'dI max/s':>8s} {'t auto':>7s} {'t max':>7s}")
    for r in rows:
        print(f"{r['scene']:<18s} {r['band']:>7s} {r['snr_auto']:9.3g} {r.get('snr_2d') or float('nan'):8.3g} "
              f"{r['snr_max']:9.3g} "
              f"{(r['snr_ratio'] or float('nan')):6.2f} {r['p_auto']:4.2f}/{r['p_max']:4.2f} "
              f"{('y' if r['arm_auto'] else 'n') + '/' + ('y' if r['arm_max'] else 'n'):>8s} "
              f"{(r['dimage_rms_sigma'] or float('nan')):8.3g} {(r['dimage_max_sigma'] or float('nan')):8.3g} "
              f"{r['time_auto_s']:7.0f} {r['time_max_s']:7.0f}")
    n_ag = sum(r["verdicts_agree"] for r in rows)
    print(f"verdicts agree in {n_ag} of {len(rows)}; wall time {sum(r['time_max_s'] for r in rows):.0f} s max vs "
          f"{sum(r['time_auto_s'] for r in rows):.0f} s auto")
    for tag, msg in done.get("refused", {}).items():
        print(f"  max refused for {tag}: {msg}")
    if rows:
        figure(rows)
        print("wrote figures/fidelity_auto_vs_max.png, figures/fidelity_auto_vs_max.json")


if __name__ == "__main__":
    main()
