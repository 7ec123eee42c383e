"""Calibrate the paper-like arm-interarm check against S/N_spiral (docs/detect.md, section 3).

For the Hall et al. (2016) Fig. 6.8 discs (R = 100 au, Mdot = 2.8e-7, 1e-7, 5e-8 Msun/yr, m = 10,
140 pc, well-mixed dust, a_max = 2 mm) at 220 and 680 GHz (C40-8, 1 h, paper PWV), the sky image
x = <x> + d is split into its azimuthal average and its spiral part; the spiral is scaled,
x_f = <x> + f d, so that S/N_spiral = f S/N_1 spans 3-300, and each x_f is observed in beam mode
with K independent noise draws. The fraction of draws where the arm check (C(r) > 3 sigma over
>= 1 beam in radius) says "detected" is fitted with a logistic in ln S/N (pooled over the scenes,
and per scene to show the scatter). Writes sgdisc/data/detect/calibration.json and
figures/detect_probability.png; prints the table.

    python3 experiments/detect_calibration.py [--trials 48] [--quick]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from sgdisc import detect, pipeline
from sgdisc.observe import make_beam_observer
from sgdisc.observe import uv as uvm

ROOT = pathlib.Path(__file__).resolve().parents[1]


def scene_points(state, k, n_trials, n_amp, seed=0):
    f = state["freqs"][k]
    cfg = state["config"]
    pix = state["pixel_arcsec"]
    x = np.asarray(state["images"][k])
    n = x.shape[0]
    sc = state["scenes"][f].replace(mode="beam")
    fn, info = make_beam_observer(sc, n, pix)
    beam, rms = info["beam"], info["rms_jy_beam"]
    geom = detect.disc_geometry((n, n), pix, cfg["scene"]["inclination_deg"], cfg["scene"]["pa_deg"])
    avg = np.asarray(detect.azimuthal_average(x, geom))
    d = x - avg
    pb = uvm.primary_beam((n, n), pix, f)
    s1 = np.asarray(detect.spiral_signal(x, geom, beam, pix, pb))
    snr1 = float(detect.matched_filter_snr(s1, detect.beam_noise_power((n, n), beam, pix, rms)))
    rings = detect.contrast_rings(s1, geom, beam, r_max=state["r_edge_au"] / cfg["scene"]["distance_pc"])
    batched = jax.jit(jax.vmap(lambda img, key: fn(img, key)[0], in_axes=(None, 0)))
    amps = np.geomspace(3.0 / snr1, 300.0 / snr1, n_amp)
    rows = []
    for j, a in enumerate(amps):
        keys = jax.random.split(jax.random.PRNGKey(seed * 1000 + 17 * k + j), n_trials)
        imgs = np.asarray(batched(jnp.asarray(avg + a * d), keys))
        chk = detect.spiral_check(imgs, rings, rms)
        rows.append((a * snr1, float(np.mean(chk["detected"])), float(np.mean(chk["fraction"]))))
    return snr1, rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=48)
    ap.add_argument("--amplitudes", type=int, default=14)
    ap.add_argument("--quick", action="store_true", help="one disc only (2.8e-7)")
    args = ap.parse_args()
    mdots = (2.8e-7,) if args.quick else (2.8e-7, 1e-7, 5e-8)
    allpts, per_scene = [], {}
    t0 = time.time()
    for mdot in mdots:
        cfg = pipeline.validate_config({"disc": {"mdot_msun_yr": mdot}})
        state = pipeline.run(cfg, stop_after="images", log=None)
        for k, f in enumerate(state["freqs"]):
            snr1, rows = scene_points(state, k, args.trials, args.amplitudes)
            name = f"Mdot={mdot:.2g}, {f:g} GHz"
            per_scene[name] = {"snr_spiral_model": snr1, "rows": rows}
            allpts += rows
            print(f"{name}: S/N_spiral of the model = {snr1:.3g}  ({time.time() - t0:.0f} s)", flush=True)
            for s, p, fr in rows:
                print(f"    S/N {s:8.3g}   p(detected) {p:5.3f}   mean fraction {fr:5.3f}")
    snr = np.array([r[0] for r in allpts])
    p = np.array([r[1] for r in allpts])
    cal = detect.fit_calibration(snr, p, args.trials, source=(
        f"experiments/detect_calibration.py: Fig. 6.8 discs {list(mdots)} Msun/yr x 220/680 GHz, 140 pc, "
        f"C40-8 1 h, beam mode, {args.trials} noise draws x {args.amplitudes} spiral amplitudes each"))
    fits = {}
    for name, d in per_scene.items():
        r = np.array(d["rows"])
        c = detect.fit_calibration(r[:, 0], r[:, 1], args.trials)
        fits[name] = (c.snr50, c.width)
    print(f"\npooled logistic: S/N_50 = {cal.snr50:.3g}, width (in ln S/N) = {cal.width:.3g}")
    print(f"{'scene':<28s} {'S/N_model':>10s} {'S/N_50':>8s} {'width':>6s}")
    for name, (s50, w) in fits.items():
        print(f"{name:<28s} {per_scene[name]['snr_spiral_model']:10.3g} {s50:8.3g} {w:6.3g}")
    if not args.quick:
        out = ROOT / "sgdisc" / "data" / "detect" / "calibration.json"
        d = cal.to_json()
        d["per_scene"] = {k: {"snr50": v[0], "width": v[1], "snr_spiral_model": per_scene[k]["snr_spiral_model"]}
                          for k, v in fits.items()}
        out.write_text(json.dumps(d, indent=1))
        print("wrote", out.relative_to(ROOT))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for name, d in per_scene.items():
        r = np.array(d["rows"])
        ax.plot(r[:, 0], r[:, 1], "o", ms=4, label=name)
    xs = np.geomspace(snr.min(), snr.max(), 200)
    ax.plot(xs, cal.probability(xs), "k-", lw=2, label=f"pooled logistic: S/N$_{{50}}$ = {cal.snr50:.3g}")
    ax.set_xscale("log")
    ax.set_xlabel("S/N$_{spiral}$ (matched filter, noise-free)")
    ax.set_ylabel("p(arm-interarm > 3σ over ≥ 1 beam)")
    ax.set_title(f"Detection probability, {args.trials} noise draws per point (beam mode)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(ROOT / "figures" / "detect_probability.png", dpi=120)
    print("wrote figures/detect_probability.png", f"({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
