"""Calibrate the paper-like arm-interarm check against S/N_spiral (docs/detect.md, section 3).

For the Hall et al. (2016) Fig. 6.8 discs (R = 100 au, Mdot = 2.8e-7, 1e-7, 5e-8 Msun/yr, m = 10,
140 pc, well-mixed dust, a_max = 2 mm) at 220 and 680 GHz (C40-8, 1 h, paper PWV), the sky image
x = <x> + d is split into its azimuthal average and its spiral part; the spiral is scaled,
x_f = <x> + f d, so that S/N_spiral = f S/N_1 spans 3-300, and each x_f is observed in beam mode
with K independent noise draws. The fraction of draws where the arm check (C(r) > 3 sigma over
>= 1 beam in radius) says "detected" is fitted with a logistic in ln S/N (pooled over the scenes,
and per scene to show the scatter). Writes sgdisc/data/detect/calibration.json and
figures/detect_probability.png; prints the table.

``--mode uv`` does the same in the pipeline's interferometer mode (the mode ``scene.mode = "auto"``
picks for these scenes): each x_f is observed with the observe stage's uv observer
(sgdisc.observe.make_uv_observer, the chain of ``observe(..., mode="uv")``: uv tracks, NUFFT
visibilities of x_f PB, radiometer noise, Briggs weights, dirty image on the 2n grid, Hogbom CLEAN
with the exact major cycle, restored with the fitted PSF beam), and S/N_spiral is computed as
``pipeline.run`` does in uv mode: the template s = B_fit * [PB (x_f - <x_f>)] embedded in the 2n
grid, with beam-correlated noise of the predicted RMS (beam_noise_power of B_fit). One uv
observation costs ~2 s of CLEAN minor cycle (2000 components in a ~535^2 box; vmap gives no gain
on CPU, so trials run one after another), so the amplitudes are chosen in two stages per scene: a
pilot (``--pilot-trials`` draws at ``--pilot-amplitudes`` S/N values over 3-300) brackets the
transition, then ``--amplitudes`` points inside the bracket get ``--trials`` draws each; both
stages enter the binomial fit. Writes sgdisc/data/detect/calibration_uv.json and
figures/detect_probability_uv.png.

    python3 experiments/detect_calibration.py [--trials 48] [--quick]
    python3 experiments/detect_calibration.py --mode uv [--trials 16] [--amplitudes 7] [--quick]   # ~2 s per observation, 816 in all
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from sgdisc import detect, pipeline
from sgdisc.observe import coverage, make_beam_observer, make_uv_observer
from sgdisc.observe import uv as uvm
from sgdisc.observe.scene import SkyModel
from sgdisc.observe.simulate import clean_mask_radius_arcsec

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


class UVScene:
    """One scene of the uv experiment: the observe stage's uv observer for the sky x_f = <x> + f d
    (clean mask radius as observe_uv sets it, from x_f itself), the pipeline's uv-mode S/N_spiral
    and the arm-interarm rings of the 2n x 2n restored image."""

    def __init__(self, state, k):
        f = state["freqs"][k]
        cfg = state["config"]
        self.pix = pix = state["pixel_arcsec"]
        self.x = np.asarray(state["images"][k])
        self.n = n = self.x.shape[0]
        self.N = 2 * n
        self.freq = f
        self.scene = state["scenes"][f].replace(mode="uv")
        self.cov = coverage(self.scene)
        self.geom = detect.disc_geometry((n, n), pix, cfg["scene"]["inclination_deg"], cfg["scene"]["pa_deg"])
        self.avg = np.asarray(detect.azimuthal_average(self.x, self.geom))
        self.d = self.x - self.avg
        self.pb = uvm.primary_beam((n, n), pix, f)
        self.dec = cfg["scene"]["dec_deg"]
        self._obs = {}
        _, info = self.observer(self.x)
        self.beam, self.rms = info["beam"], info["rms_jy_beam"]
        self.P = detect.beam_noise_power((self.N, self.N), self.beam, pix, self.rms)
        s1 = np.asarray(detect.spiral_signal(self.x, self.geom, self.beam, pix, self.pb, n_out=self.N))
        self.snr1 = float(detect.matched_filter_snr(s1, self.P))
        geom_obs = detect.disc_geometry((self.N, self.N), pix, cfg["scene"]["inclination_deg"], cfg["scene"]["pa_deg"])
        r_max = state["r_edge_au"] / cfg["scene"]["distance_pc"]
        self.rings = detect.contrast_rings(s1, geom_obs, self.beam, r_max=r_max)

    def observer(self, img):
        """(fn, info) of make_uv_observer with observe_uv's automatic clean mask for ``img``."""
        r_mask = clean_mask_radius_arcsec(SkyModel(img, self.pix, self.freq, dec_deg=self.dec), self.scene, self.cov)
        key = round(r_mask / self.pix, 6)
        if key not in self._obs:
            self._obs[key] = make_uv_observer(self.scene, self.n, self.pix, r_mask, self.cov)
        return self._obs[key]

    def snr(self, a):
        """S/N_spiral of x_a as pipeline.run computes it in uv mode."""
        img = self.avg + a * self.d
        s = detect.spiral_signal(img, self.geom, self.beam, self.pix, self.pb, n_out=self.N)
        return float(detect.matched_filter_snr(s, self.P))

    def point(self, a, keys):
        """(S/N_spiral, detected fraction, mean ring fraction, n) over the noise draws ``keys``."""
        img = self.avg + a * self.d
        fn, _ = self.observer(img)
        det, frac = [], []
        for key in keys:
            out = fn(jnp.asarray(img), key)
            chk = detect.spiral_check(out["image"], self.rings, self.rms)
            det.append(bool(chk["detected"]))
            frac.append(float(chk["fraction"]))
        return self.snr(a), float(np.mean(det)), float(np.mean(frac)), len(keys)


def _bracket(rows, lo_default, hi_default):
    """(S/N below which every pilot draw failed, S/N above which every draw detected): the last
    all-zero point before the first non-zero one and the first point from which all are one."""
    s = np.array([r[0] for r in rows])
    p = np.array([r[1] for r in rows])
    nz = np.nonzero(p > 0)[0]
    lo = s[nz[0] - 1] if nz.size and nz[0] > 0 else (lo_default if nz.size else s[-1])
    not_one = np.nonzero(p < 1)[0]
    hi = s[not_one[-1] + 1] if not_one.size and not_one[-1] + 1 < s.size else (hi_default if not_one.size else s[0])
    return float(lo), float(hi)


def uv_scene_points(state, k, n_trials, n_amp, pilot_trials, pilot_amp, seed=0, check=False, log=print):
    """Pilot + bracketed amplitude scan of one scene in uv mode; rows (S/N, p, fraction, n)."""
    sc = UVScene(state, k)
    base = jax.random.PRNGKey(seed * 1000 + 17 * k + 5)
    if check:  # the observer is the observe stage's uv chain, draw for draw
        from sgdisc.observe import observe

        key = jax.random.fold_in(base, 10**6)
        ref = observe(SkyModel(sc.x, sc.pix, sc.freq, dec_deg=sc.dec), sc.scene, key, mode="uv")
        mine = sc.observer(sc.x)[0](jnp.asarray(sc.x), key)["image"]
        err = float(np.max(np.abs(mine - ref.image)) / sc.rms)
        log(f"    check: observer vs observe(mode='uv'): max |diff| = {err:.2e} sigma; beam {ref.beam} vs {sc.beam}")
        if err > 1e-6:
            raise RuntimeError("the uv observer differs from observe(mode='uv')")
    t1 = time.time()
    amps = np.geomspace(3.0 / sc.snr1, 300.0 / sc.snr1, pilot_amp)
    rows = []
    for j, a in enumerate(amps):
        keys = jax.random.split(jax.random.fold_in(base, j), pilot_trials)
        rows.append(sc.point(a, keys))
        if j == 0:
            log(f"    one uv observation: {(time.time() - t1) / pilot_trials:.2f} s (first point, compile included)")
    t_obs = (time.time() - t1) / (pilot_amp * pilot_trials)
    lo, hi = _bracket(rows, 3.0 / 1.5, 300.0 * 1.5)
    main_amps = np.geomspace(lo, hi, n_amp + 2)[1:-1] / sc.snr1
    for j, a in enumerate(main_amps):
        keys = jax.random.split(jax.random.fold_in(base, 1000 + j), n_trials)
        rows.append(sc.point(a, keys))
    rows.sort(key=lambda r: r[0])
    n_obs = pilot_amp * pilot_trials + n_amp * n_trials
    info = {"bracket": [lo, hi], "s_per_obs_pilot": t_obs, "n_obs": n_obs, "wall_s": time.time() - t1,
            "beam_arcsec": [sc.beam.bmaj, sc.beam.bmin], "rms_jy_beam": sc.rms}
    return sc.snr1, rows, info


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--mode", choices=("beam", "uv"), default="beam")
    ap.add_argument("--trials", type=int, default=None, help="noise draws per amplitude (beam 48, uv 16)")
    ap.add_argument("--amplitudes", type=int, default=None, help="amplitudes per scene (beam 14, uv 7 in the bracket)")
    ap.add_argument("--pilot-trials", type=int, default=4, help="uv: draws per pilot amplitude")
    ap.add_argument("--pilot-amplitudes", type=int, default=6, help="uv: pilot amplitudes over S/N 3-300")
    ap.add_argument("--quick", action="store_true", help="one disc only (2.8e-7); writes no file")
    ap.add_argument("--refit", action="store_true",
                    help="refit the pooled and per-band logistics from the points stored in the mode's JSON (no runs)")
    args = ap.parse_args()
    uv = args.mode == "uv"
    trials = args.trials if args.trials is not None else (16 if uv else 48)
    n_amp = args.amplitudes if args.amplitudes is not None else (7 if uv else 14)
    mdots = (2.8e-7,) if args.quick else (2.8e-7, 1e-7, 5e-8)
    allpts, per_scene = [], {}
    t0 = time.time()
    out_json = ROOT / "sgdisc" / "data" / "detect" / ("calibration_uv.json" if uv else "calibration.json")
    old = json.loads(out_json.read_text()) if args.refit else None
    if args.refit:
        mdots = ()
        for name, d in old["per_scene"].items():
            if "points" not in d:
                raise SystemExit(f"--refit: {out_json.name} stores no points for {name!r}; rerun without --refit")
            per_scene[name] = {"snr_spiral_model": d["snr_spiral_model"], "rows": [tuple(r) for r in d["points"]],
                               **{q: d[q] for q in ("bracket", "beam_arcsec", "rms_jy_beam") if q in d}}
            allpts += per_scene[name]["rows"]
    for mdot in mdots:
        cfg = pipeline.validate_config({"disc": {"mdot_msun_yr": mdot}})
        state = pipeline.run(cfg, stop_after="images", log=None)
        for k, f in enumerate(state["freqs"]):
            name = f"Mdot={mdot:.2g}, {f:g} GHz"
            print(name, flush=True)
            if uv:
                snr1, rows, info = uv_scene_points(state, k, trials, n_amp, args.pilot_trials, args.pilot_amplitudes,
                                                   check=not per_scene)
            else:
                snr1, rows = scene_points(state, k, trials, n_amp)
                rows = [r + (trials,) for r in rows]
                info = {}
            per_scene[name] = {"snr_spiral_model": snr1, "rows": rows, **info}
            allpts += rows
            print(f"{name}: S/N_spiral of the model = {snr1:.3g}  ({time.time() - t0:.0f} s)", flush=True)
            for s, p, fr, nt in rows:
                print(f"    S/N {s:8.3g}   p(detected) {p:5.3f}   mean fraction {fr:5.3f}   n {nt:3d}", flush=True)
    snr = np.array([r[0] for r in allpts])
    p = np.array([r[1] for r in allpts])
    ntr = np.array([r[3] for r in allpts])
    if uv:
        source = (f"experiments/detect_calibration.py --mode uv: Fig. 6.8 discs {list(mdots)} Msun/yr x 220/680 GHz, "
                  f"140 pc, C40-8 1 h, uv mode (uv sampling, Briggs 0.5, Hogbom CLEAN, restored image; S/N_spiral "
                  f"on the 2n grid with the fitted PSF beam), per scene {args.pilot_trials} noise draws x "
                  f"{args.pilot_amplitudes} pilot amplitudes + {trials} draws x {n_amp} amplitudes in the transition")
    else:
        source = (f"experiments/detect_calibration.py: Fig. 6.8 discs {list(mdots)} Msun/yr x 220/680 GHz, 140 pc, "
                  f"C40-8 1 h, beam mode, {trials} noise draws x {n_amp} spiral amplitudes each")
    if args.refit:
        source = old["source"]
    cal = detect.fit_calibration(snr, p, ntr, source=source)
    # per band: the transition S/N differs between 220 and 680 GHz (docs/detect.md), so each band gets its
    # own table and the pipeline uses the nearest one (Calibration.probability(snr, freq_ghz))
    band_of = {name: float(name.split(",")[1].split()[0]) for name in per_scene}
    bands = []
    for fb in sorted(set(band_of.values())):
        rr = np.array([r for name, d in per_scene.items() if band_of[name] == fb for r in d["rows"]])
        bands.append((fb, detect.fit_calibration(rr[:, 0], rr[:, 1], rr[:, 3])))
    cal = dataclasses.replace(cal, bands=tuple(bands))
    fits = {}
    for name, d in per_scene.items():
        r = np.array(d["rows"])
        c = detect.fit_calibration(r[:, 0], r[:, 1], r[:, 3])
        fits[name] = (c.snr50, c.width)
    print(f"\npooled logistic: S/N_50 = {cal.snr50:.3g}, width (in ln S/N) = {cal.width:.3g}")
    for fb, cb in cal.bands:
        print(f"  {fb:g} GHz only: S/N_50 = {cb.snr50:.3g}, width = {cb.width:.3g}")
    print(f"{'scene':<28s} {'S/N_model':>10s} {'S/N_50':>8s} {'width':>6s}")
    for name, (s50, w) in fits.items():
        print(f"{name:<28s} {per_scene[name]['snr_spiral_model']:10.3g} {s50:8.3g} {w:6.3g}")
    if not args.quick:
        out = out_json
        d = cal.to_json()
        d["per_scene"] = {k: {"snr50": v[0], "width": v[1], "snr_spiral_model": per_scene[k]["snr_spiral_model"]}
                          for k, v in fits.items()}
        d["mode"] = args.mode
        for k in fits:
            d["per_scene"][k].update({q: per_scene[k][q] for q in ("bracket", "beam_arcsec", "rms_jy_beam")
                                      if q in per_scene[k]})
            d["per_scene"][k]["points"] = [list(r) for r in per_scene[k]["rows"]]  # (S/N, p, mean fraction, draws)
        d["wall_s"] = old.get("wall_s") if args.refit else round(time.time() - t0, 1)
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
    for (fb, cb), col in zip(cal.bands, ("tab:blue", "tab:red", "tab:green")):
        ax.plot(xs, cb.probability(xs), "-", color=col, lw=1.5,
                label=f"{fb:g} GHz logistic: S/N$_{{50}}$ = {cb.snr50:.3g}")
    beam_cal = detect.load_calibration(mode="beam") if uv else None
    if beam_cal is not None:
        ax.plot(xs, beam_cal.probability(xs), "k--", lw=1,
                label=f"beam-mode calibration: S/N$_{{50}}$ = {beam_cal.snr50:.3g}")
    ax.set_xscale("log")
    ax.set_xlabel("S/N$_{spiral}$ (matched filter, noise-free)")
    ax.set_ylabel("p(arm-interarm > 3σ over ≥ 1 beam)")
    per_point = (f"{args.pilot_trials} (pilot) or {trials} noise draws per point (uv mode, CLEAN)" if uv
                 else f"{trials} noise draws per point (beam mode)")
    ax.set_title(f"Detection probability, {per_point}", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    name = "detect_probability_uv.png" if uv else "detect_probability.png"
    if args.quick:  # a one-disc check: the stored figure stays as it is
        print(f"--quick: figures/{name} not written ({time.time() - t0:.0f} s)")
        return
    fig.savefig(ROOT / "figures" / name, dpi=120)
    print(f"wrote figures/{name}", f"({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
