"""The detectability maps' surrogate of the blind search: p_blind(S/N_spiral) per band (docs/detect.md §5).

The blind spiral search (sgdisc.blind; docs/detect.md section 5) is too slow per map point, so the
batched map path (sgdisc.detect_map) needs a cheap stand-in: p_blind(S/N_spiral), the fraction of
noise realisations the full blind search detects (FAP <= 1.35e-3) as a function of the oracle
S/N_spiral of the map path, fitted per band with detect.fit_calibration (logistic in ln S/N).

Calibration sample: discs on the map's axes (Mdot 1e-8 - 1e-6 Msun/yr, R_out 25 - 200 au, T_irr 0
and 30 K, m = 10, a_max = 2 mm, 140 pc, C40-8 1 h, paper PWV, Briggs 0.5, face-on), each on the
very scene and grid the map gives it (sgdisc.pipeline's detect quantity set: detect_map.map_grid,
detect_map.make_map_scene, the star's flux and heating), in beam mode. Per disc: the oracle
S/N_spiral from detect_map.detect_batch (what the map stores) and the full beam-mode blind search
(blind.make_beam_search: image minus its ring average, the log-spiral bank, normalisation on 32
noise-only images, a null of ``n_null`` spiral-free observations = the same disc rendered with
A = 0, the same observer and independent noise; p_detected from the null's own noise draws, each
scored without its twin, as blind.blind_detection). Everything is linear in the data, so each
disc is also scored at other noise levels for free (experiments/blind_roc.py's trick):
z = z(signal) / f + z(noise) with f = S/N_0 / target, putting every disc at the target oracle
S/N values ``TARGETS``.

Resolution gate: the bank only holds templates whose arm spacing 2 pi r sin(p) / m is >= 2 FWHM,
so a disc whose m = 10 spiral never reaches that spacing inside r_edge is not detected blindly at
any S/N; the surrogate is p_blind = p(S/N_spiral) of the band's table where ``resolvable`` holds,
else 0 (the caller applies the gate; its constants are stored under ``resolution_gate``).

Hold-out: the discs are split (every third one held out); the logistic is fitted to the other
resolvable discs' (S/N, p, n_real) and compared with the held-out discs' full-search p. The
stored table (sgdisc/data/detect/calibration_blind.json, ``detect.load_calibration(mode="blind")``)
is that training fit, so the agreement numbers describe the table shipped. ``--refit`` refits and
redraws from the samples stored in the JSON (seconds).

Maps: ``--maps`` reads the map scans (out/detect_maps/detect_map_<d>pc.h5 of
experiments/detect_maps.py if present, else runs the scan of examples/scan_detect_map.toml at
``--map-n`` x ``--map-n`` under out/blind_calibration/), recomputes p from the stored S/N_spiral
with both the oracle beam calibration (calibration.json) and p_blind, counts the points whose
verdict (p >= 0.5) changes, and draws figures/detect_maps_blind.png.

    python3 experiments/blind_calibration.py [--n-null 200] [--quick]   # calibration + figure (~11 min)
    python3 experiments/blind_calibration.py --refit                    # refit from the stored samples
    python3 experiments/blind_calibration.py --maps [--map-n 16] [--distances 140]

Prints tables; writes figures/blind_calibration.png, the JSON table, figures/detect_maps_blind.png.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import os
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from sgdisc import blind, detect, detect_map, detect_scan, pipeline  # noqa: F401  (detect_scan: the 'detect' set)
from sgdisc import constants as const

jax.config.update("jax_enable_x64", True)

ROOT = pathlib.Path(__file__).resolve().parents[1]
OUT_JSON = detect.CALIBRATION_FILE.with_name("calibration_blind.json")
DISTANCE = 140.0
BANDS = (220.0, 680.0)
# discs of the map's axes (Mdot [Msun/yr], R_out [au], T_irr [K])
# (R_out <= 150 au: the 680 GHz images of larger discs, up to 1000^2 pixels, cost ~4x more per realisation)
SAMPLE = ((3e-8, 60.0, 0.0), (1e-7, 40.0, 0.0), (1e-7, 120.0, 0.0), (2.8e-7, 100.0, 0.0), (3e-7, 150.0, 0.0),
          (6e-7, 70.0, 0.0), (1e-6, 130.0, 30.0), (4e-7, 90.0, 30.0), (2e-7, 30.0, 0.0),
          # around the 220 GHz resolution limit of the m = 10 spiral (r_edge ~ 11 FWHM ~ 80 au at 140 pc)
          (3e-7, 55.0, 0.0), (3e-7, 65.0, 0.0), (3e-7, 75.0, 0.0), (3e-7, 85.0, 0.0))
QUICK_SAMPLE = ((1e-7, 40.0, 0.0), (2.8e-7, 100.0, 0.0), (6e-7, 70.0, 0.0))
TARGETS = (2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 5.5, 6.0, 7.0, 8.0, 10.0)


def _load_detect_maps():
    spec = importlib.util.spec_from_file_location("detect_maps_exp", ROOT / "experiments" / "detect_maps.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _options():
    """The map's [detect] options as pipeline's detect quantity set sees them."""
    import tomllib

    doc = tomllib.loads((ROOT / "examples" / "scan_detect_map.toml").read_text())
    opt = dict(detect_scan.DETECT_OPTIONS)
    opt.update({k: v for k, v in doc["detect"].items() if k in opt})
    return opt


# ----------------------------------------------------------------- resolution gate
M_ARMS, B_PITCH = 10.0, 0.38  # the map's spiral (Hall et al. 2016 Eq. 9): m = 10, b = 0.38 (pitch 20.8 deg)
LAMBDA_BEAMS = 2.0  # blind.make_bank's min_wavelength_beams
# the bank also wants the resolvable window [r_res, r_edge] >= 2 FWHM wide; the full search still
# detects discs with r_edge - r_res = +0.9 and -0.6 FWHM (S/N_50 6.9 and 8.3, 220 GHz) and none at
# -1.1 FWHM or less, so the gate asks r_edge >= r_res only (chosen on the sample: see docs/detect.md)
MIN_WINDOW_FWHM = 0.0


def band_fwhm(freq):
    """Geometric-mean FWHM [arcsec] of the map's beam in this band (the bank's resolution unit)."""
    sc = detect_map.make_map_scene(freq, DISTANCE, 100.0)
    return float(np.sqrt(sc.beam.bmaj * sc.beam.bmin))


def resolvable(r_edge_au, fwhm_arcsec, distance_pc=DISTANCE, m=M_ARMS, b=B_PITCH):
    """The surrogate's resolution gate with this script's constants: detect.blind_resolvable (the one
    implementation; r_res = LAMBDA_BEAMS FWHM m / (2 pi sin p) <= r_edge/d - MIN_WINDOW_FWHM FWHM)."""
    return detect.blind_resolvable(r_edge_au, distance_pc, fwhm_arcsec, m=m, b=b, min_wavelength_beams=LAMBDA_BEAMS,
                                   min_window_fwhm=MIN_WINDOW_FWHM)


# --------------------------------------------------------------------------- one disc
def _disc_scene(freq, mdot, r_out, t_irr, opt, distance=DISTANCE):
    """Profile, map scene (the map's own grid for this disc), star and oracle S/N_spiral."""
    from sgdisc.disc import solve_disc_cgs
    from sgdisc.rt import Star

    prof = solve_disc_cgs(np.array([mdot]) * const.MSUN_PER_YR, np.array([1.0]) * const.M_SUN, np.array([t_irr]),
                          np.array([0.01]), np.array([1.0]) * const.AU, np.array([r_out]) * const.AU)
    flags = detect_map._disc_flags(prof)
    r_edge = float(flags["r_edge_au"][0])
    pix, npix = detect_scan._detect_map_grid(freq, distance, r_edge, opt)
    scene = detect_scan._detect_map_scene(freq, distance, pix, npix, opt)
    st, sp = pipeline.DEFAULT_CONFIG["star"], pipeline.DEFAULT_CONFIG["spiral"]
    star = Star(st["radius_rsun"] * const.R_SUN, st["teff_k"], const.M_SUN)
    r = detect_map.detect_batch(scene, None, None, profile=prof, m=10.0, a_au=sp["a_au"], b=sp["b"], t_irr_k=t_irr,
                                a_max_um=2000.0, star=star, amplitude=sp["amplitude"], arm_check=False)
    return prof, scene, star, sp, r_edge, float(r["snr_spiral"][0]), bool(flags["fragments"][0])


def _skies(scene, prof, star, sp, t_irr):
    """Sky image and its A = 0 (spiral-free) twin on the map's sub-pixels [Jy/pixel]."""
    items = detect_map._items(prof, 1, 10.0, sp["a_au"], sp["b"], t_irr, 2000.0, 0.01, scene)
    nu = scene.freq_ghz * 1e9
    from sgdisc.blackbody import planck_nu

    f_star = float(np.pi * (star.rstar_cm / (scene.distance_pc * const.PC)) ** 2
                   * float(planck_nu(nu, star.teff_k)) / const.JY)
    one = jax.tree_util.tree_map(lambda x: x[0], items[:6])
    sky, axi = detect_map._sky_image(detect_map._consts(scene), *one, nu_hz=nu, star=star, amplitude=sp["amplitude"],
                                     npix=scene.npix, n_sub=scene.n_sub,
                                     omega_pix=(scene.pixel_arcsec * const.ARCSEC) ** 2, cos_i=1.0, f_star=f_star,
                                     with_axi=True)
    c = scene.npix // 2  # the star is in both (the A = 0 image is returned without it)
    axi = axi.at[c - 1:c + 1, c - 1:c + 1].add(0.25 * f_star)
    return np.asarray(sky), np.asarray(axi)


def _p_at(srch, z_noise, zs_null, zs_real, fac, n_real):
    """p_detected of the real disc at ``fac`` x the noise (blind.blind_detection's estimator)."""
    S_null = srch.statistic(z_noise + zs_null / fac)[0]
    S_real = srch.statistic(z_noise[:n_real] + zs_real / fac)[0]
    fap = np.array([blind.false_alarm_probability(S_real[i], np.delete(S_null, i))[0][0] for i in range(n_real)])
    return float(np.mean(fap <= blind.FAP_3SIGMA))


def score_disc(freq, mdot, r_out, t_irr, opt, n_null, seed, targets=TARGETS, distance=DISTANCE):
    """Oracle S/N_0 and the full blind search's p_detected at oracle S/N = each target."""
    t0 = time.perf_counter()
    prof, scene, star, sp, r_edge, snr0, frag = _disc_scene(freq, mdot, r_out, t_irr, opt, distance)
    row = {"freq_ghz": freq, "mdot_msun_yr": mdot, "r_out_au": r_out, "t_irr_k": t_irr, "r_edge_au": r_edge,
           "fragments": frag, "npix": scene.npix, "snr_oracle": snr0, "status": "ok"}
    if not snr0 > 0:
        row["status"] = "no spiral signal"
        return row
    sky, axi = _skies(scene, prof, star, sp, t_irr)
    obs = scene.observer
    zeros = jnp.zeros_like(jnp.asarray(sky))
    fwhm = float(np.sqrt(scene.beam.bmaj * scene.beam.bmin))
    try:
        search = blind.make_beam_search(sky.shape, scene.pixel_arcsec, 0.0, 0.0, r_edge / distance, fwhm,
                                        noise_fn=lambda k: obs(zeros, k)[0])
    except blind.UnresolvedDisc as exc:
        row["status"] = f"not resolved ({exc})"
        return row
    _, s_real = obs(jnp.asarray(sky), jax.random.PRNGKey(0))
    _, s_null = obs(jnp.asarray(axi), jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(seed)
    k_norm, k_null = jax.random.split(key)
    z_norm = blind._noise_z(search, k_norm, 32, 8)
    norm = blind._smooth_norm(np.mean(np.abs(z_norm) ** 2, axis=0), search.bank.valid)
    srch = dataclasses.replace(search, norm=norm)
    z_noise = blind._noise_z(srch, k_null, n_null, 8)
    zs_null = np.asarray(srch.project(jnp.asarray(s_null)[None]))
    zs_real = np.asarray(srch.project(jnp.asarray(s_real)[None]))
    row["n_templates"] = srch.bank.n_templates
    row["fwhm_arcsec"], row["distance_pc"] = fwhm, float(distance)
    row["p_native"] = _p_at(srch, z_noise, zs_null, zs_real, 1.0, n_null)
    row["targets"] = list(targets)
    row["p_full"] = [_p_at(srch, z_noise, zs_null, zs_real, snr0 / t, n_null) for t in targets]
    row["n_real"] = n_null
    row["wall_s"] = time.perf_counter() - t0
    return row


# ------------------------------------------------------------------------ calibration
def calibrate(args):
    opt = _options()
    sample = QUICK_SAMPLE if args.quick else SAMPLE
    rows = []
    for f in BANDS:
        for i, (md, ro, ti) in enumerate(sample):
            r = score_disc(f, md, ro, ti, opt, args.n_null, args.seed + 100 * i + int(f))
            r["held_out"] = (i % 3 == 2)
            rows.append(r)
            extra = (f"p at native noise {r['p_native']:.2f}, {r['n_templates']} templates, {r['wall_s']:.0f} s"
                     if r["status"] == "ok" else r["status"])
            print(f"  {f:g} GHz, Mdot {md:.2g}, R_out {ro:g} au (edge {r['r_edge_au']:.0f}), T_irr {ti:g} K, "
                  f"npix {r['npix']}: oracle S/N {r['snr_oracle']:.3g}; {extra}", flush=True)
    fit_and_report(rows, args)


def fit_and_report(rows, args):
    """Per-band logistic fits on the training discs, the stored table, the agreement tables."""
    cals, agree = {}, []
    src = (f"experiments/blind_calibration.py: beam mode (the map's path), {DISTANCE:g} pc, C40-8 1 h, paper PWV, "
           f"Briggs 0.5, face-on, m = 10; p = fraction of {args.n_null} noise realisations the full blind search "
           f"(sgdisc.blind, FAP <= {blind.FAP_3SIGMA:g}, {args.n_null} spiral-free null) detects, at oracle "
           f"S/N_spiral (detect_map) {min(TARGETS):g}-{max(TARGETS):g} by noise rescaling; logistic fit in ln S/N "
           f"per band on the training discs (every third disc held out); seed {args.seed}")
    ok_all = [r for r in rows if r["status"] == "ok"]
    fwhm = {f: band_fwhm(f) for f in BANDS}
    plain = {}
    for r in ok_all:
        r["resolvable"] = bool(resolvable(r["r_edge_au"], fwhm[r["freq_ghz"]]))
    for f in BANDS:
        ok = [r for r in ok_all if r["freq_ghz"] == f]
        tr = [r for r in ok if not r["held_out"] and r["resolvable"]]
        cat = lambda rs, k: np.concatenate([r[k] for r in rs])  # noqa: E731
        cals[f] = detect.fit_calibration(cat(tr, "targets"), cat(tr, "p_full"), args.n_null, source=src)
        trp = [r for r in ok if not r["held_out"]]
        plain[f] = detect.fit_calibration(cat(trp, "targets"), cat(trp, "p_full"), args.n_null)
        print(f"{f:g} GHz (FWHM {fwhm[f]:.4f}\"): S/N_50 = {cals[f].snr50:.3g}, width {cals[f].width:.3g} in ln S/N "
              f"(resolvable training discs); S/N-only fit on all training discs: {plain[f].snr50:.3g}, "
              f"{plain[f].width:.3g}")
        for r in ok:
            # each disc alone: where its own p crosses 1/2 (the scatter the surrogate cannot follow)
            with np.errstate(over="ignore"):
                c1 = detect.fit_calibration(r["targets"], r["p_full"], args.n_null)
            r["snr50_own"] = c1.snr50 if max(r["p_full"]) >= 0.5 else float("inf")
            ps = cals[f].probability(np.asarray(r["targets"])) * r["resolvable"]
            pp = plain[f].probability(np.asarray(r["targets"]))
            for t, pf, pq, p0 in zip(r["targets"], r["p_full"], ps, pp):
                agree.append((f, r["held_out"], r["mdot_msun_yr"], r["r_out_au"], t, pf, float(pq), float(p0)))
    tr_all = [r for r in ok_all if not r["held_out"] and r["resolvable"]]
    pooled = detect.fit_calibration(np.concatenate([r["targets"] for r in tr_all]),
                                    np.concatenate([r["p_full"] for r in tr_all]), args.n_null, source=src)
    cal = dataclasses.replace(pooled, bands=tuple(sorted(cals.items())))
    d = cal.to_json()
    d["samples"] = rows
    d["n_null"] = args.n_null
    d["resolution_gate"] = {
        "rule": ("p_blind = 0 unless resolvable: r_edge/d - r_res >= min_window_fwhm FWHM, r_res = "
                 "min_wavelength_beams FWHM m / (2 pi sin p), m = 10, p = atan(0.38) (the radius beyond which "
                 "the true spiral's arm spacing passes blind.make_bank's resolution criterion); where resolvable, "
                 "p(S/N_spiral) of the band's table"), "m": M_ARMS, "b": B_PITCH,
        "min_wavelength_beams": LAMBDA_BEAMS, "min_window_fwhm": MIN_WINDOW_FWHM,
        "fwhm_arcsec": {f"{f:g}": fwhm[f] for f in BANDS}, "distance_pc": DISTANCE}
    out = pathlib.Path(args.out_json)
    out.write_text(json.dumps(d, indent=1, default=float))
    print(f"wrote {out}")
    print("\nPer disc: oracle S/N at native noise, p_full there, and the S/N where its own p crosses 1/2")
    print("| band | Mdot | R_out [au] | T_irr [K] | npix | templates | S/N_0 | p_full(S/N_0) | own S/N_50 | resolvable "
          "| held out |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in ok_all:
        print(f"| {r['freq_ghz']:g} | {r['mdot_msun_yr']:.2g} | {r['r_out_au']:g} | {r['t_irr_k']:g} | {r['npix']} | "
              f"{r['n_templates']} | {r['snr_oracle']:.3g} | {r['p_native']:.2f} | {r['snr50_own']:.3g} | "
              f"{'yes' if r['resolvable'] else 'no'} | {'yes' if r['held_out'] else ''} |")
    ag = np.array([(a[0], a[1], a[4], a[5], a[6], a[7]) for a in agree], dtype=float)
    print("\nHeld-out discs, points in the transition: full blind search vs surrogate")
    print("| band | Mdot [Msun/yr] | R_out [au] | oracle S/N | p_full | p_surrogate | abs diff | S/N-only fit |")
    print("|---|---|---|---|---|---|---|---|")
    for a in agree:
        if a[1] and (0.0 < a[5] < 1.0 or 0.02 < a[6] < 0.98):
            print(f"| {a[0]:g} GHz | {a[2]:.2g} | {a[3]:g} | {a[4]:g} | {a[5]:.2f} | {a[6]:.2f} | {abs(a[5] - a[6]):.2f} "
                  f"| {a[7]:.2f} |")
    for f in BANDS:
        for ho, lab in ((0.0, "training"), (1.0, "held-out")):
            s = ag[(ag[:, 0] == f) & (ag[:, 1] == ho)]
            if s.size:
                binerr = np.sqrt(np.maximum(s[:, 3] * (1 - s[:, 3]), 0.25 / args.n_null) / args.n_null)
                for col, what in ((4, "gated surrogate"), (5, "S/N-only fit")):
                    dd = np.abs(s[:, 3] - s[:, col])
                    print(f"{f:g} GHz {lab}, {what}: {len(s)} points, mean |diff| {dd.mean():.3f}, max {dd.max():.3f}, "
                          f"rms {np.sqrt(np.mean(dd ** 2)):.3f}; within 2 binomial sigma {np.mean(dd <= 2 * binerr):.2f};"
                          f" verdict (p >= 0.5) disagreements {int(np.sum((s[:, 3] >= 0.5) != (s[:, col] >= 0.5)))}")
    figure_calibration(rows, cals, args)
    return cal


def figure_calibration(rows, cals, args):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    oracle = detect.load_calibration(mode="beam")
    fig, axs = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for a, f in zip(axs, BANDS):
        for k, r in enumerate([r for r in rows if r["freq_ghz"] == f and r["status"] == "ok"]):
            lab = (f"Ṁ {r['mdot_msun_yr']:.2g}, R {r['r_out_au']:g} au, T$_{{irr}}$ {r['t_irr_k']:g} K "
                   f"(S/N$_0$ {r['snr_oracle']:.3g}){' held out' if r['held_out'] else ''}")
            a.plot(r["targets"], r["p_full"], "s" if r["held_out"] else "o", ms=4, mfc="none" if r["held_out"] else None,
                   color=f"C{k % 10}", label=lab)
        x = np.geomspace(1.0, 200.0, 300)
        a.plot(x, cals[f].probability(x), "k-", lw=1.5, label=f"p_blind fit: S/N$_{{50}}$ = {cals[f].snr50:.3g}")
        if oracle is not None:
            s50 = dict(oracle.bands)[oracle.band_for(f)].snr50 if oracle.bands else oracle.snr50
            a.plot(x, oracle.probability(x, f), "k--", lw=1, label=f"oracle calibration (arm check, §3): S/N$_{{50}}$ = {s50:.3g}")
        a.set_xscale("log")
        a.set_xlabel("oracle S/N$_{spiral}$ (detect_map, beam mode)")
        a.set_title(f"{f:g} GHz, {DISTANCE:g} pc, C40-8 1 h, beam mode", fontsize=9)
        a.legend(fontsize=5.5, loc="lower right")
        a.axhline(0.5, color="0.6", lw=0.6)
    axs[0].set_ylabel(f"p(blind detection, FAP ≤ {blind.FAP_3SIGMA:g})")
    fig.suptitle("Surrogate of the blind search for the detectability maps: full search (points; open = held out) "
                 "and the logistic fit", fontsize=9)
    fig.tight_layout()
    out = ROOT / "figures" / "blind_calibration.png"
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


# -------------------------------------------------------------------------------- maps
def maps(args):
    from sgdisc.scan import read_scan, run_scan

    dm = _load_detect_maps()
    cal_o = detect.load_calibration(mode="beam")
    scans = {}
    for d in args.distances:
        full = ROOT / "out" / "detect_maps" / f"detect_map_{d:g}pc.h5"
        if full.exists() and not args.rerun_maps:
            scans[d] = read_scan(full)
            print(f"{d:g} pc: read {full.relative_to(ROOT)}")
            continue
        h5 = ROOT / "out" / "blind_calibration" / f"detect_map_{d:g}pc_n{args.map_n}.h5"
        h5.parent.mkdir(parents=True, exist_ok=True)
        if not h5.exists() or args.rerun_maps:
            t0 = time.perf_counter()
            rep = run_scan(dm.load(args.map_n, d, {}), h5, overwrite=True, backend="serial", progress=False)
            print(f"{d:g} pc: {rep.n_computed} points in {time.perf_counter() - t0:.0f} s, status {rep.status_counts} "
                  f"(load {os.getloadavg()[0]:.1f})", flush=True)
        scans[d] = read_scan(h5)
    cal_b = detect.load_calibration(path=args.out_json)
    if cal_b is None:
        raise SystemExit(f"no {args.out_json}: run the calibration first (the map scans are kept)")
    gate = json.loads(pathlib.Path(args.out_json).read_text())["resolution_gate"]
    figure_maps(scans, cal_o, cal_b, gate, ROOT / "figures" / "detect_maps_blind.png")


def _r_edge_grid(md, R, t_irr):
    """Edge radius [au] of every (Mdot, R_out) map disc (the scans do not store it): the map's own
    solve (pipeline's detect quantity set: physical preset, M* = 1, alpha 0.01, r_in 1 au)."""
    from sgdisc.disc import solve_disc_cgs

    M, RR = np.meshgrid(md, R, indexing="ij")
    n = M.size
    prof = solve_disc_cgs(M.ravel() * const.MSUN_PER_YR, np.full(n, const.M_SUN), np.full(n, float(t_irr)),
                          np.full(n, 0.01), np.full(n, const.AU), RR.ravel() * const.AU, preset="physical")
    return detect_map._disc_flags(prof)["r_edge_au"].reshape(M.shape)


def figure_maps(scans, cal_o, cal_b, gate, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(d, f) for d in sorted(scans, reverse=True) for f in BANDS]
    t_irrs = scans[next(iter(scans))].axes["t_irr_k"]
    fig, axs = plt.subplots(len(rows), len(t_irrs), figsize=(4.0 * len(t_irrs), 3.3 * len(rows)), squeeze=False,
                            sharex=True, sharey=True)
    print("\n| d | band | T_irr | points | detectable & stable, oracle cal. | p_blind | verdict changes (-> yes / -> no) "
          "| Mdot range, p_blind |")
    print("|---|---|---|---|---|---|---|---|")
    tot = [0, 0, 0]
    for i, (d, f) in enumerate(rows):
        s = scans[d]
        jf = int(np.nonzero(s.axes["freq_ghz"] == f)[0][0])
        md, R = s.axes["mdot_msun_yr"], s.axes["r_out_au"]
        for j, tk in enumerate(t_irrs):
            a = axs[i, j]
            sel = (0, jf, j)
            snr = np.asarray(s["detect/snr_spiral"][sel])
            fin = np.isfinite(snr)
            po = np.where(fin, cal_o.probability(np.nan_to_num(snr), f), np.nan)
            res = resolvable(_r_edge_grid(md, R, tk), gate["fwhm_arcsec"][f"{f:g}"], distance_pc=d,
                             m=gate["m"], b=gate["b"])  # (the gate's constants are this script's)
            if "p_detect_blind" in s.data["detect"]:  # the scan's own surrogate (its scene's beam and distance)
                pb = np.asarray(s["detect/p_detect_blind"][sel], dtype=np.float64)
            else:  # an older scan: p_blind from the stored S/N and the calibration beam
                pb = np.where(fin, cal_b.probability(np.nan_to_num(snr), f) * res, np.nan)
            frag = np.asarray(s["detect/fragments"][sel])
            erased = np.asarray(s["detect/spiral_erased"][sel])
            X, Y = np.meshgrid(R, md)
            im = a.pcolormesh(X, Y, np.log10(np.maximum(snr, 1e-3)), vmin=-2, vmax=3, cmap="viridis", shading="nearest")
            a.contourf(X, Y, erased.astype(float), levels=[0.5, 1.5], colors="none", hatches=["...."])
            a.contourf(X, Y, frag.astype(float), levels=[0.5, 1.5], colors="none", hatches=["////"])
            a.contour(X, Y, frag.astype(float), levels=[0.5], colors="r", linewidths=1.2)
            if (~res).any() and res.any():
                a.contour(X, Y, res.astype(float), levels=[0.5], colors="c", linewidths=0.8, linestyles=":")
            for p, col, ls in ((pb, "orange", "-"), (po, "w", "--")):
                if np.nanmax(p) >= 0.5 > np.nanmin(p):
                    a.contour(X, Y, np.nan_to_num(p), levels=[0.5], colors=col, linewidths=1.5, linestyles=ls)
            ok_b = (np.nan_to_num(pb) >= 0.5) & ~frag
            ok_o = (np.nan_to_num(po) >= 0.5) & ~frag
            vb, vo = np.nan_to_num(pb) >= 0.5, np.nan_to_num(po) >= 0.5
            up, down = int(np.sum(vb & ~vo)), int(np.sum(~vb & vo))
            tot[0] += up
            tot[1] += down
            tot[2] += vb.size
            rng = f"{md[ok_b.any(1)].min():.2g} - {md[ok_b.any(1)].max():.2g}" if ok_b.any() else "none"
            print(f"| {d:g} pc | {f:g} GHz | {tk:g} K | {vb.size} | {ok_o.sum()} | {ok_b.sum()} | {up + down} "
                  f"({up} / {down}) | {rng} |")
            a.set_title(f"{d:g} pc, {f:g} GHz, T$_{{irr}}$ = {tk:g} K: {ok_b.sum()} (oracle cal. {ok_o.sum()}) "
                        "detectable & stable", fontsize=6)
            a.set_yscale("log")
            if i == len(rows) - 1:
                a.set_xlabel("R$_{out}$ [au]")
            if j == 0:
                a.set_ylabel("Ṁ [M$_\\odot$/yr]")
    print("(surrogate p_blind = p(S/N_spiral) of the band's table where the true m = 10 spiral is resolvable by the bank, "
          "else 0)")
    print(f"all panels: {tot[0] + tot[1]} of {tot[2]} points change verdict (p >= 0.5, fragmentation ignored): "
          f"{tot[0]} become detectable, {tot[1]} stop being")
    cb = fig.colorbar(im, ax=axs, fraction=0.02, pad=0.01)
    cb.set_label("log$_{10}$ S/N$_{spiral}$ (oracle)")
    fig.suptitle("Spiral detectability with the blind-search surrogate p_blind (C40-8, 1 h, paper PWV, beam mode; "
                 "thin-disc images; experiments/blind_calibration.py)\norange: p_blind = 0.5; white dashed: p = 0.5 of the "
                 "oracle calibration (arm check, calibration.json); cyan dotted: m = 10 spiral resolvable by the bank "
                 "(to its right);\nred hatched: fragments; dotted hatching: irradiation erases the spiral", fontsize=8)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    print(f"wrote {path}")


# ------------------------------------------------------------------ the check at another distance
# discs of the map's axes for the check at 50 pc (4 per band; near the 220 GHz gate: R_out = 25 au, r_res = 24 au)
CHECK_SAMPLE = {220.0: ((1e-7, 40.0, 0.0), (2.8e-7, 100.0, 0.0), (3e-8, 60.0, 0.0), (1e-7, 25.0, 0.0)),
                680.0: ((1e-7, 40.0, 0.0), (2.8e-7, 60.0, 0.0), (3e-7, 30.0, 30.0), (6e-7, 50.0, 0.0))}


def check_distance(args):
    """The surrogate (calibrated at 140 pc) against the full blind search at ``args.check_distance`` on the
    map's own scene there (experiments/detect_maps.py's DISTANCE_OVERRIDES included): mean |p_full - p_blind|
    over the rescaled S/N values, per band; writes out/blind_calibration/check_<d>pc.json."""
    d = float(args.check_distance)
    opt = _options()
    opt.update(_load_detect_maps().DISTANCE_OVERRIDES.get(d, {}))
    cal_b = detect.load_calibration(path=args.out_json)
    rows = []
    t_all = time.perf_counter()
    for f in BANDS:
        for i, (md, ro, ti) in enumerate(CHECK_SAMPLE[f][:args.check_n]):
            r = score_disc(f, md, ro, ti, opt, args.n_null, args.seed + 1000 + 100 * i + int(f), distance=d)
            if r["status"] == "ok":
                r["p_surrogate"] = detect.blind_probability(np.asarray(r["targets"]), f, r["r_edge_au"], d,
                                                            r["fwhm_arcsec"], calibration=cal_b).tolist()
                r["p_surrogate_native"] = float(detect.blind_probability(r["snr_oracle"], f, r["r_edge_au"], d,
                                                                         r["fwhm_arcsec"], calibration=cal_b))
                dd = np.abs(np.subtract(r["p_full"], r["p_surrogate"]))
                extra = (f"p_full at native S/N {r['p_native']:.2f} (surrogate {r['p_surrogate_native']:.2f}); "
                         f"mean |dp| {dd.mean():.3f}, max {dd.max():.2f}; {r['n_templates']} templates, "
                         f"{r['wall_s']:.0f} s")
            else:
                extra = r["status"]
            rows.append(r)
            print(f"  {d:g} pc, {f:g} GHz, Mdot {md:.2g}, R_out {ro:g} au (edge {r['r_edge_au']:.0f}), T_irr {ti:g} K, "
                  f"npix {r['npix']}: oracle S/N {r['snr_oracle']:.3g}; {extra} (load {os.getloadavg()[0]:.1f})",
                  flush=True)
    print(f"\n| band | disc (Mdot, R_out, T_irr) | S/N_0 | r_edge - r_res [FWHM] | "
          + " | ".join(f"S/N {t:g}" for t in TARGETS if t in (3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0)) + " | mean abs dp |")
    print("|---|---|---|---|" + "---|" * 7 + "---|")
    allp = {f: [] for f in BANDS}
    for r in rows:
        if r["status"] != "ok":
            print(f"| {r['freq_ghz']:g} GHz | {r['mdot_msun_yr']:.2g}, {r['r_out_au']:g} au, {r['t_irr_k']:g} K | "
                  f"{r['snr_oracle']:.3g} | | {r['status']} |")
            continue
        marg = (r["r_edge_au"] / d - detect.blind_resolution_radius(r["fwhm_arcsec"])) / r["fwhm_arcsec"]
        cells = [f"{pf:.2f} / {ps:.2f}" for t, pf, ps in zip(r["targets"], r["p_full"], r["p_surrogate"])
                 if t in (3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0)]
        dd = np.abs(np.subtract(r["p_full"], r["p_surrogate"]))
        allp[r["freq_ghz"]].append(np.stack([r["p_full"], r["p_surrogate"]]))
        print(f"| {r['freq_ghz']:g} GHz | {r['mdot_msun_yr']:.2g}, {r['r_out_au']:g} au, {r['t_irr_k']:g} K | "
              f"{r['snr_oracle']:.3g} | {marg:+.1f} | " + " | ".join(cells) + f" | {dd.mean():.3f} |")
    summary = {}
    for f in BANDS:
        if allp[f]:
            a = np.concatenate(allp[f], axis=1)
            dd = np.abs(a[0] - a[1])
            summary[f"{f:g}"] = {"discs": len(allp[f]), "points": int(dd.size), "mean_abs_dp": float(dd.mean()),
                                 "max_abs_dp": float(dd.max()),
                                 "verdict_disagreements": int(np.sum((a[0] >= 0.5) != (a[1] >= 0.5)))}
            print(f"{d:g} pc, {f:g} GHz: {len(allp[f])} discs ({dd.size} points): mean |p_full - p_blind| "
                  f"{dd.mean():.3f}, max {dd.max():.2f}, verdict (p >= 0.5) disagreements "
                  f"{summary[f'{f:g}']['verdict_disagreements']}")
    print(f"(p_full / p_surrogate; n_null = n_real = {args.n_null}; {time.perf_counter() - t_all:.0f} s wall, "
          f"load {os.getloadavg()})")
    out = ROOT / "out" / "blind_calibration" / f"check_{d:g}pc.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"distance_pc": d, "summary": summary, "rows": rows, "n_null": args.n_null},
                              indent=1, default=float))
    print(f"wrote {out.relative_to(ROOT)}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-null", type=int, default=200)
    ap.add_argument("--seed", type=int, default=17)
    ap.add_argument("--quick", action="store_true", help="3 discs per band")
    ap.add_argument("--out-json", default=str(OUT_JSON))
    ap.add_argument("--maps", action="store_true", help="only the maps (needs the stored calibration)")
    ap.add_argument("--refit", action="store_true", help="refit and redraw from the samples stored in --out-json")
    ap.add_argument("--map-n", type=int, default=16)
    ap.add_argument("--distances", type=float, nargs="+", default=[140.0])
    ap.add_argument("--rerun-maps", action="store_true")
    ap.add_argument("--check-distance", type=float, default=None,
                    help="score CHECK_SAMPLE with the full search at this distance and compare with the surrogate")
    ap.add_argument("--check-n", type=int, default=4, help="discs per band of CHECK_SAMPLE")
    args = ap.parse_args(argv)
    if args.check_distance is not None:
        check_distance(args)
    elif args.refit:
        d = json.loads(pathlib.Path(args.out_json).read_text())
        args.n_null = int(d.get("n_null", args.n_null))
        fit_and_report(d["samples"], args)
    elif not args.maps:
        calibrate(args)
    else:
        maps(args)


if __name__ == "__main__":
    sys.exit(main())
