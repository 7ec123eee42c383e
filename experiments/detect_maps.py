"""Detectability maps over (Mdot, R_out): T_irr = 0, 10, 30 K x 220, 680 GHz x 140, 50 pc.

Runs the scan of ``examples/scan_detect_map.toml`` (quantity set ``detect``, fidelity auto: thin-disc
images batched by ``sgdisc.detect_map``; C40-8, 1 h, paper PWV, beam mode), one scan file per
distance, and draws figures/detect_maps.png: log S/N_spiral in colour, the p_blind = 0.5 contour
(solid orange: the stored ``p_detect_blind``, the blind search's surrogate, what an observer could
claim) beside the oracle p = 0.5 contour (white dashed: ``p_detect_spiral``'s calibration of the
paper-like arm check on the oracle S/N, recomputed from the stored S/N), the fragmentation region (hatched;
Hall et al. 2016 Fig. 6.5's boundary) and the region where irradiation erases the spirals
(dotted; more than half the disc mass at irradiation-dominated radii). Prints per panel the
points detectable (p >= 0.5, not fragmenting) by each, and the timing table: wall and CPU time of
each map and of the whole set (compilation included), points/s, the warm per-point cost by
fidelity path (batched thin vs pipeline.run per point) and the projection to a cluster; the load
average with it. figures/detect_maps_timing.json is merged per distance (one process per
distance may run: ``--distances 140 --no-figure`` and ``--distances 50 --no-figure --no-costs``,
then ``--figure-only --distances 140 50``, which adds the counts).

    python3 experiments/detect_maps.py [--n 32] [--distances 140 50] [--resume] [--h5-dir out/detect_maps]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import time
import tomllib

import numpy as np

from sgdisc import detect, pipeline  # pipeline registers the 'detect' quantity set
from sgdisc.scan import read_scan, run_scan

CAL = detect.load_calibration()

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIG = ROOT / "examples" / "scan_detect_map.toml"
# at 50 pc the 680 GHz images need (140/50)^2 = 7.8x the pixels of 140 pc: sampled at bmin/3 without
# sub-pixels there (S/N_spiral within 3 % of the converged value, docs/detect.md) to stay affordable
DISTANCE_OVERRIDES = {50.0: {"pixels_per_bmin": 3.0, "n_sub": 1}}


def load(n, distance, overrides):
    doc = tomllib.loads(CONFIG.read_text())
    doc["axes"]["distance_pc"] = [float(distance)]
    doc["axes"]["mdot_msun_yr"]["n"] = n
    doc["axes"]["r_out_au"]["n"] = n
    doc["detect"].update(DISTANCE_OVERRIDES.get(float(distance), {}))
    doc["detect"].update(overrides)
    return doc


def load_avg():
    try:
        return os.getloadavg()
    except OSError:  # pragma: no cover
        return (float("nan"),) * 3


def per_point_costs(distance):
    """Warm cost of one point, batched thin path vs pipeline.run (fidelity auto, beam mode)."""
    from sgdisc import constants as const
    from sgdisc import detect_map, rt

    star = rt.Star(2.325 * const.R_SUN, 4350.0, const.M_SUN)
    rows = []
    for f in (220.0, 680.0):
        sc = detect_map.make_map_scene(f, distance, 100.0)
        t0 = time.perf_counter()
        detect_map.detect_batch(sc, 2.8e-7, 100.0, star=star, arm_check=False)
        t_first = time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in range(3):
            detect_map.detect_batch(sc, 2.8e-7, 100.0, star=star, arm_check=False)
        t_warm = (time.perf_counter() - t0) / 3
        t0 = time.perf_counter()
        detect_map.detect_batch(sc, 2.8e-7, 100.0, star=star, arm_check=True)
        t_arm = time.perf_counter() - t0
        doc = {"disc": {"mdot_msun_yr": 2.8e-7}, "scene": {"freq_ghz": [f], "distance_pc": distance, "mode": "beam"}}
        cfg = pipeline.validate_config(doc)
        t0 = time.perf_counter()
        pipeline.run(cfg, write=False, log=None)
        t_run1 = time.perf_counter() - t0
        t0 = time.perf_counter()
        pipeline.run(cfg, write=False, log=None)
        t_run = time.perf_counter() - t0
        rows.append({"freq_ghz": f, "distance_pc": distance, "npix": sc.npix, "thin_batched_first_s": t_first,
                     "thin_batched_warm_s": t_warm, "thin_batched_arm_check_s": t_arm,
                     "pipeline_run_first_s": t_run1, "pipeline_run_warm_s": t_run})
    return rows


def _p_blind(s, sel, snr):
    """The stored p_detect_blind (the scan's surrogate with the map scene's own beam and distance);
    an older scan without it gives NaN (rerun the map)."""
    if "p_detect_blind" in s.data["detect"]:
        return np.asarray(s["detect/p_detect_blind"][sel], dtype=np.float64)
    return np.full(np.shape(snr), np.nan)


def figure(scans, path):
    """figures/detect_maps.png and the per-panel counts; returns the counts (list of dicts)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(d, f) for d in sorted(scans, reverse=True) for f in (220.0, 680.0)]
    t_irrs = scans[next(iter(scans))].axes["t_irr_k"]
    fig, axs = plt.subplots(len(rows), len(t_irrs), figsize=(4.0 * len(t_irrs), 3.3 * len(rows)), squeeze=False,
                            sharex=True, sharey=True)
    counts = []
    print("\n| d | band | T_irr | points | detectable & stable: oracle (p_detect_spiral) | blind surrogate (p_detect_blind) "
          "| Mdot range, blind |")
    print("|---|---|---|---|---|---|---|")
    for i, (d, f) in enumerate(rows):
        s = scans[d]
        jf = int(np.nonzero(s.axes["freq_ghz"] == f)[0][0])
        md, R = s.axes["mdot_msun_yr"], s.axes["r_out_au"]
        for j, tk in enumerate(t_irrs):
            a = axs[i, j]
            sel = (0, jf, j)
            snr = s["detect/snr_spiral"][sel]
            # oracle p from the stored S/N with the calibration now stored (beam mode: the batched map path; the
            # band's own table), so the figure follows a recalibration without rerunning the map
            p = np.where(np.isfinite(snr), CAL.probability(np.nan_to_num(snr), f), np.nan)
            pb = _p_blind(s, sel, snr)
            frag = s["detect/fragments"][sel]
            erased = s["detect/spiral_erased"][sel]
            X, Y = np.meshgrid(R, md)
            im = a.pcolormesh(X, Y, np.log10(np.maximum(snr, 1e-3)), vmin=-2, vmax=3, cmap="viridis", shading="nearest")
            a.contourf(X, Y, erased.astype(float), levels=[0.5, 1.5], colors="none", hatches=["...."])
            a.contour(X, Y, erased.astype(float), levels=[0.5], colors="w", linewidths=0.8, linestyles=":")
            a.contourf(X, Y, frag.astype(float), levels=[0.5, 1.5], colors="none", hatches=["////"])
            a.contour(X, Y, frag.astype(float), levels=[0.5], colors="r", linewidths=1.2)
            # the blind surrogate (solid orange) and the oracle arm-check calibration (dashed white)
            for q, col, ls in ((pb, "orange", "-"), (p, "w", "--")):
                if np.nanmax(np.nan_to_num(q)) >= 0.5 > np.nanmin(np.nan_to_num(q)):
                    a.contour(X, Y, np.nan_to_num(q), levels=[0.5], colors=col, linewidths=1.6, linestyles=ls)
            ok = (np.nan_to_num(p) >= 0.5) & ~frag
            ok_b = (np.nan_to_num(pb) >= 0.5) & ~frag
            rng = f"{md[ok_b.any(1)].min():.2g} - {md[ok_b.any(1)].max():.2g}" if ok_b.any() else "none"
            n_done = int(np.sum(np.asarray(s.done[sel])))  # a scan still running: only its finished points count
            if n_done < ok.size:
                rng += f" (partial: {n_done} of {ok.size} points computed)"
            counts.append({"distance_pc": d, "freq_ghz": f, "t_irr_k": float(tk), "points": int(ok.size),
                           "computed": n_done,
                           "oracle": int(ok.sum()), "blind": int(ok_b.sum()), "blind_mdot_range": rng,
                           "max_snr": float(np.nanmax(snr))})
            a.set_title(f"{d:g} pc, {f:g} GHz, T$_{{irr}}$ {tk:g} K: {ok_b.sum()} blind / {ok.sum()} arm check"
                        + ("" if n_done == ok.size else f" ({n_done} done)"), fontsize=7)
            print(f"| {d:g} pc | {f:g} GHz | {tk:g} K | {ok.size} | {ok.sum()} | {ok_b.sum()} | {rng} |")
            a.set_yscale("log")
            if i == len(rows) - 1:
                a.set_xlabel("R$_{out}$ [au]")
            if j == 0:
                a.set_ylabel("Ṁ [M$_\\odot$/yr]")
    cb = fig.colorbar(im, ax=axs, fraction=0.02, pad=0.01)
    cb.set_label("log$_{10}$ S/N$_{spiral}$ (oracle)")
    fig.suptitle("Spiral detectability (C40-8, 1 h, paper PWV, beam mode; thin-disc images): solid orange p_blind = 0.5 "
                 "(the blind search's surrogate, what an observer could claim), white dashed p = 0.5 of the paper-like\n"
                 "arm check (its calibration on the oracle S/N); red hatched: fragments; white dotted: "
                 "irradiation erases the spiral. Counts: p >= 0.5 and not fragmenting", fontsize=9)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    return counts


TIMING = ROOT / "figures" / "detect_maps_timing.json"


def _merge_timing(new):
    """Merge into figures/detect_maps_timing.json: each distance's map entry replaced, the rest kept (one
    process per distance may write it; --figure-only adds the counts)."""
    old = json.loads(TIMING.read_text()) if TIMING.exists() else {}
    maps = {**old.get("maps", {}), **new.get("maps", {})}
    out = {**old, **new, "maps": maps}
    TIMING.write_text(json.dumps(out, indent=1, default=str))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--distances", type=float, nargs="+", default=[140.0, 50.0])
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--h5-dir", default=str(ROOT / "out" / "detect_maps"))
    ap.add_argument("--backend", default="serial")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--pixels-per-bmin", type=float, default=None, help="override [detect] pixels_per_bmin")
    ap.add_argument("--n-sub", type=int, default=None, help="override [detect] n_sub")
    ap.add_argument("--no-costs", action="store_true", help="skip the per-point cost benchmark")
    ap.add_argument("--figure-only", action="store_true", help="redraw figures/detect_maps.png from the HDF5 files")
    ap.add_argument("--no-figure", action="store_true",
                    help="skip the figure (several processes running one distance each; redraw with --figure-only)")
    args = ap.parse_args()
    if args.figure_only:
        scans = {d: read_scan(pathlib.Path(args.h5_dir) / f"detect_map_{d:g}pc.h5") for d in args.distances}
        counts = figure(scans, ROOT / "figures" / "detect_maps.png")
        _merge_timing({"counts": counts})
        return print("wrote figures/detect_maps.png")
    over = {}
    if args.pixels_per_bmin is not None:
        over["pixels_per_bmin"] = args.pixels_per_bmin
    if args.n_sub is not None:
        over["n_sub"] = args.n_sub
    h5dir = pathlib.Path(args.h5_dir)
    h5dir.mkdir(parents=True, exist_ok=True)
    timing = {"load_start": load_avg(), "maps": {},
              "machine": (f"{os.cpu_count()} CPUs, shared (load averages per map under maps.*); serial backend, "
                          f"one process for the distances {args.distances}")}
    scans = {}
    t_all = time.perf_counter()
    for d in args.distances:
        doc = load(args.n, d, over)
        path = h5dir / f"detect_map_{d:g}pc.h5"
        t0, c0, l0 = time.perf_counter(), time.process_time(), load_avg()
        rep = run_scan(doc, path, resume=args.resume, overwrite=not args.resume, backend=args.backend,
                       workers=args.workers, progress=True)
        wall = time.perf_counter() - t0
        timing["maps"][f"{d:g}"] = {"points": rep.n_points, "computed": rep.n_computed, "wall_s": wall,
                                    "cpu_s": time.process_time() - c0, "n": args.n, "load_start": l0,
                                    "load_after": load_avg(), "status": rep.status_counts,
                                    "detect_options": {k: doc["detect"][k] for k in ("pixels_per_bmin", "n_sub",
                                                                                     "arm_check")}}
        print(f"{d:g} pc: {rep.n_computed} points in {wall:.0f} s ({rep.n_computed / max(wall, 1e-9):.2f} points/s), "
              f"status {rep.status_counts}", flush=True)
        scans[d] = read_scan(path)
    timing["total_wall_s"] = time.perf_counter() - t_all
    if not args.no_figure:
        timing["counts"] = figure(scans, ROOT / "figures" / "detect_maps.png")
        print("wrote figures/detect_maps.png")
    if not args.no_costs:
        timing["per_point"] = per_point_costs(140.0)
    timing["load_end"] = load_avg()
    timing = _merge_timing(timing)
    print(f"\nload average at start {timing['load_start']}, end {timing['load_end']} (2-core machine, shared)")
    print(f"{'map':>10s} {'points':>7s} {'wall [s]':>9s} {'points/s':>9s}")
    for d, m in timing["maps"].items():
        c = m.get("computed", m.get("points", 0))
        print(f"{d + ' pc':>10s} {c:7d} {m['wall_s']:9.0f} {c / max(m['wall_s'], 1e-9):9.2f}  CPU {m.get('cpu_s', float('nan')):.0f} s")
    print(f"{'all':>10s} {sum(m.get('computed', m.get('points', 0)) for m in timing['maps'].values()):7d} "
          f"{timing['total_wall_s']:9.0f}")
    if "per_point" in timing:
        print(f"\n{'band':>8s} {'d/pc':>5s} {'npix':>5s} {'thin 1st':>9s} {'thin warm':>10s} {'+arm chk':>9s} "
              f"{'run 1st':>8s} {'run warm':>9s} {'speed-up':>9s}")
        for r in timing["per_point"]:
            print(f"{r['freq_ghz']:8g} {r['distance_pc']:5g} {r['npix']:5d} {r['thin_batched_first_s']:9.2f} "
                  f"{r['thin_batched_warm_s']:10.3f} {r['thin_batched_arm_check_s']:9.3f} {r['pipeline_run_first_s']:8.1f} "
                  f"{r['pipeline_run_warm_s']:9.2f} {r['pipeline_run_warm_s'] / r['thin_batched_warm_s']:9.0f}x")
    for d, m in timing["maps"].items():
        rate = m.get("computed", m.get("points", 0)) / max(m["wall_s"], 1e-9)
        print(f"cluster projection, {d} pc map: {rate / 1:.2f} points/s on this process (one worker, compile included); "
              f"N workers ~ N x that once each has compiled its image sizes (chunks are independent)")


if __name__ == "__main__":
    main()
