"""Hall et al. (2016) Fig. 6.9 (50 pc vs 140 pc) and Hall (2018) Fig. 7.1 (well-mixed vs trapped dust) remade.

Every disc is the Fig. 6.8 one (R = 100 au, m = 10, a_max = 2 mm, face-on, C40-8, 1 h, Briggs 0.5,
paper PWV, seed 0) at Mdot = 2.8e-7, 1e-7, 5e-8 Msun/yr, run through ``sgdisc.pipeline.run``:

  * Fig. 6.9: well-mixed dust at 50 pc and at 140 pc, one run with both bands (220 and 680 GHz)
    per (Mdot, distance) -> figures/detect_fig6_9.png (rows = distance x band, columns = Mdot);
  * Fig. 7.1: 140 pc, 220 GHz only, well-mixed and Stokes-trapped dust ({"dust": {"trapping": True}}),
    one run each (so both share the camera: same pixel and field) -> figures/detect_fig7_1.png
    (rows = mixed / trapped observed images, and the sky models' arm/interarm ratio against
    radius, or with ``--row3 diff`` the trapped-minus-mixed sky-model difference).

Panels: the restored noisy observation (obs_<band>.fits) in mJy/beam, white contours at 3 sigma
multiples (``pipeline._contour_levels``), the restoring beam in the lower left corner (drawn enlarged,
and so labelled, where the true beam would be smaller than 2.5 % of the panel); titles with the oracle
upper bound (S/N_spiral, p(detected), peak/sigma, the arm check: docs/detect.md sections 1-3) and the
blind search's verdict (FAP, p_detected, best m: section 5) with the claim an observer could make from
it. No residual-map row: pipeline.run writes the residual (image minus axisymmetric model) only into
its preview PNG, not as FITS. Prints a table (paper verdict, oracle, arm check, blind statistic, FAP,
detected, p_detected +- error, best m / pitch) and the paper's verdicts beside both of ours; writes
figures/detect_paper_figures.json (every number, the blind blocks, each run's wall time and fidelity
choices).

    python3 experiments/detect_paper_figures.py [--fig 6.9|7.1|both] [--fidelity auto|max]
                                                [--row3 contrast|diff] [--stretch linear|asinh]
                                                [--runs DIR] [--n-null N] [--n-real N]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile
import time
import traceback

import numpy as np

from sgdisc import pipeline
from sgdisc.observe import read_image

ROOT = pathlib.Path(__file__).resolve().parents[1]
MDOTS = (2.8e-7, 1e-7, 5e-8)
DISTANCES = (50.0, 140.0)
BANDS = (220.0, 680.0)
ZOOM = 1.12  # half-width of the panels: ZOOM x disc edge radius / distance
RING_AU = 2.0  # radial bin of the sky-model contrast profiles [au]
VMIN_SIGMA = 5.0  # colour scales start at max(image minimum, -5 sigma)
BEAM_MIN_FRAC = 0.025  # beams smaller than this fraction of the panel width are drawn enlarged


# ------------------------------------------------------------------------- the blind verdict (docs/detect.md 5)
DEFAULT_BLIND_SIZES = (200, 100)  # [detect] n_null, n_real of pipeline.validate_config


def fap_text(b) -> str:
    """The blind search's false-alarm probability as the summary gives it: "< 1e-12" where the Gumbel
    tail fell below blind.FAP_FLOOR (method "gumbel-floor": only "far beyond the null"), else 2 digits."""
    if b is None or b.get("false_alarm_probability") is None:
        return "-"
    fap = b["false_alarm_probability"]
    return f"< {fap:.0e}" if "gumbel-floor" in b.get("method", "") else f"{fap:.2g}"


def blind_short(b) -> str:
    """One short line for a panel title: "blind: FAP < 1e-12, p=1.00 (m=10)" or "blind: not detected, FAP 0.3"."""
    if b is None:
        return "blind: off"
    if b.get("status") != "ok":
        return f"blind: {b.get('status')}"
    p = b.get("p_detected")
    ps = "" if p is None else f", p={p:.2f}"
    sizes = ("" if (b.get("n_null"), b.get("n_real")) == DEFAULT_BLIND_SIZES
             else f" [n {b['n_null']}/{b['n_real']}]")
    if b["detected"]:
        return f"blind: FAP {fap_text(b)}{ps} (m={b['best_m']}){sizes}"
    return f"blind: not detected, FAP {fap_text(b)}{ps}{sizes}"


def observer_claim(o) -> str:
    """The verdict an observer could claim from this observation (the blind search's, not the oracle's):
    "spirals detected" where its FAP passes the 3-sigma threshold, with "(in most realisations)" or
    "(this realisation only: p_detected < 0.5)"; else "no spiral detection"; "arms not resolved" where no
    template of the bank resolves the disc."""
    b = o.get("blind")
    if b is None:
        return "no blind search (oracle only)"
    if b.get("status") != "ok":
        return "arms not resolved: no claim"
    p = b.get("p_detected")
    if b["detected"]:
        return "spirals detected" + ("" if p is None else (" (robust)" if p >= 0.5 else " (lucky: p<0.5)"))
    return "no spiral detection" + ("" if p is None or p < 0.5 else " (unlucky: p>=0.5)")


def blind_row(o) -> dict:
    """The blind block's numbers for a table row / the JSON (None where the search is off)."""
    b = o.get("blind")
    if b is None:
        return {"blind_statistic": None, "blind_fap": None, "blind_fap_text": "-", "blind_detected": None,
                "blind_p_detected": None, "blind_p_detected_error": None, "blind_best_m": None,
                "blind_best_pitch_deg": None, "observer_claim": observer_claim(o)}
    t = b.get("best_template") or {}
    return {"blind_statistic": b.get("statistic"), "blind_fap": b.get("false_alarm_probability"),
            "blind_fap_text": fap_text(b), "blind_detected": bool(b["detected"]),
            "blind_p_detected": b.get("p_detected"), "blind_p_detected_error": b.get("p_detected_error"),
            "blind_best_m": b.get("best_m"), "blind_best_pitch_deg": t.get("pitch_deg"),
            "blind_n_null": b.get("n_null"), "blind_n_real": b.get("n_real"), "blind_status": b.get("status"),
            "observer_claim": observer_claim(o)}


BLIND_NOTE = ("blind: the observer's spiral search (FAP of this observation against a spiral-free null; detected at "
              "FAP ≤ 1.35e-3;\np = p_detected over noise realisations, robust: p ≥ 0.5; [n a/b]: n_null/n_real where not "
              "200/100). Simulated thermal noise only; disc centre, inclination and PA known")
# (* after p_det: the blind search ran with other n_null / n_real than the defaults; the JSON has them)
TABLE_HDR = (f"{'oracle S/N,p [ub]':>17s} {'arms':>4s} {'blind':>6s} {'FAP':>8s} {'det':>3s} "
             f"{'p_det±err':>10s} {'m/pitch':>9s}  observer claim")


def table_cells(o) -> str:
    """The oracle (upper bound), arm check and blind columns of a printed table row."""
    p = o["p_detect_spiral"]
    orc = f"{o['snr_spiral']:.3g}, {('-' if p is None else f'{p:.2f}')}"
    chk = o["spiral_check_noisy"]
    r = blind_row(o)
    st = "-" if r["blind_statistic"] is None else f"{r['blind_statistic']:.3g}"
    det = "-" if r["blind_detected"] is None else ("yes" if r["blind_detected"] else "no")
    pd = ("-" if r["blind_p_detected"] is None else
          f"{r['blind_p_detected']:.2f}±{(r['blind_p_detected_error'] or 0.0):.2f}"
          + ("" if (r.get("blind_n_null"), r.get("blind_n_real")) == DEFAULT_BLIND_SIZES else "*"))
    mp = ("-" if r["blind_best_m"] is None else
          f"{r['blind_best_m']}/{r['blind_best_pitch_deg']:+.1f}°" if r["blind_best_pitch_deg"] is not None
          else f"{r['blind_best_m']}")
    return (f"{orc:>17s} {('yes' if chk['detected'] else 'no'):>4s} {st:>6s} {r['blind_fap_text']:>8s} {det:>3s} "
            f"{pd:>10s} {mp:>9s}  {r['observer_claim']}")


def paper_verdict(mdot, dpc, band, dust, two_band=True) -> str:
    """What Hall et al. (2016) / Hall (2018) say about this disc, as docs/detect.md records it ("-" where
    they name no verdict for it; the 680-vs-220 GHz comparison only for a run with both bands)."""
    if dust == "trapped" and dpc == 140.0 and band == "220GHz":
        return "detectable (H18)" if np.isclose(mdot, 5e-8) else "-"
    if dust == "mixed" and dpc == 50.0 and band == "220GHz" and np.isclose(mdot, 2.8e-7):
        return "detectable (H16)"
    if dust == "mixed" and dpc == 140.0 and band == "220GHz" and np.isclose(mdot, 5e-8):
        return "not detect. (H18)"
    if dust == "mixed" and dpc == 140.0 and two_band:
        return "680 > 220 (H16)"
    return "-"


def _tag(mdot, dpc, freqs, trapping):
    return f"mdot{mdot:.2g}_{dpc:g}pc_{'+'.join(f'{f:g}' for f in freqs)}GHz_{'trap' if trapping else 'mixed'}"


def scene_doc(mdot, dpc, freqs, trapping, fidelity, detect=None):
    """The config document of one paper disc (``detect``: optional [detect] overrides, e.g. n_null)."""
    doc = {"fidelity": fidelity, "seed": 0, "disc": {"mdot_msun_yr": mdot},
           "scene": {"distance_pc": dpc, "freq_ghz": list(freqs)}, "dust": {"trapping": trapping}}
    if detect:
        doc["detect"] = dict(detect)
    return doc


def _same_scene(a, b, loose):
    """Configs equal; with ``loose``, up to the blind search's sample sizes ([detect] n_null, n_real)."""
    if not loose:
        return a == b
    strip = lambda c: {**c, "detect": {k: v for k, v in c.get("detect", {}).items() if k not in ("n_null", "n_real")}}
    return strip(a) == strip(b)


def run_scene(doc, out, loose=False):
    """pipeline.run(doc) into ``out``, or the summary already there when it was run with the same
    (validated) config -- so that a kept --runs folder is not recomputed. Returns (summary, info):
    info = {reused, wall_s, loadavg_start, loadavg_end} (the run's own wall time and 1-min load
    averages, kept in out/script_run.json; a read-back run without that file gets the pipeline's total).
    ``loose``: also read back a kept run that differs only in [detect] n_null / n_real (its blind block
    records the sizes it used)."""
    import os

    cfg = pipeline.validate_config(doc)
    out = pathlib.Path(out)
    f, fi = out / "summary.json", out / "script_run.json"
    if f.exists():
        old = json.loads(f.read_text())
        if _same_scene(old.get("config"), json.loads(json.dumps(cfg, default=pipeline._json_default)), loose):
            info = json.loads(fi.read_text()) if fi.exists() else {"wall_s": old["timings_s"].get("total")}
            return old, {**info, "reused": True}
    # (pipeline.run no longer refuses a grid over choose_grid's cell limit: thin runs write model.h5
    # on the arm-resolving grid, 3D runs coarsen the cells to the finest that fits; recorded in
    # fidelity.choices.grid_beam_au)
    l0, t0 = os.getloadavg()[0], time.perf_counter()
    s = pipeline.run(cfg, out_dir=out, previews=False, log=None)
    info = {"wall_s": time.perf_counter() - t0, "loadavg_start": l0, "loadavg_end": os.getloadavg()[0]}
    fi.write_text(json.dumps(info))
    return s, {**info, "reused": False}


def one_run(mdot, dpc, freqs, trapping, fidelity, tmp, detect=None, loose=False):
    """One pipeline.run; returns a record with the summary numbers and the images (or the error)."""
    doc = scene_doc(mdot, dpc, freqs, trapping, fidelity, detect)
    tag = _tag(mdot, dpc, freqs, trapping)
    rec = {"tag": tag, "mdot": mdot, "distance_pc": dpc, "freq_ghz": list(freqs),
           "dust": "trapped" if trapping else "mixed", "fidelity": fidelity, "config": doc}
    out = pathlib.Path(tmp) / tag
    t0 = time.perf_counter()
    try:
        s, info = run_scene(doc, out, loose)
    except Exception as exc:  # keep going: one failed run leaves an empty panel, not an empty figure
        rec["wall_s"] = time.perf_counter() - t0
        rec["error"] = f"{type(exc).__name__}: {exc}"
        print(f"  {tag}: FAILED after {rec['wall_s']:.0f} s: {rec['error']}", flush=True)
        traceback.print_exc()
        return rec
    rec["wall_s"] = info["wall_s"]
    rec["run_info"] = info
    rec["timings_s"] = s["timings_s"]
    rec["fidelity_choices"] = {k: v.get("value") for k, v in s["fidelity"]["choices"].items()}
    rec["disc"] = s["disc"]
    rec["image"] = s["image"]
    rec["observations"], rec["_images"] = {}, {}
    for band, o in s["observations"].items():
        obs, ho = read_image(out / f"obs_{band}.fits")
        sky, hs = read_image(out / f"sky_{band}.fits")
        rec["_images"][band] = {"obs": obs, "obs_pix": abs(ho["CDELT1"]) * 3600.0,
                                "sky": sky, "sky_pix": abs(hs["CDELT1"]) * 3600.0}
        rec["observations"][band] = {k: o[k] for k in (
            "mode", "rms_jy_beam", "peak_snr", "peak_jy_beam", "snr_spiral", "snr_spiral_raw", "p_detect_spiral",
            "spiral_check_noisy", "spiral_check_noiseless", "flux_model_jy", "flux_recovered_jy", "beam_arcsec",
            "beam_pa_deg", "pwv_mm", "blind")}
        rms = o["rms_jy_beam"]  # how much of the restored field is structure rather than noise
        rec["observations"][band]["restored_field"] = {
            "frac_above_3sigma": float(np.mean(obs > 3 * rms)), "frac_below_minus3sigma": float(np.mean(obs < -3 * rms)),
            "min_over_sigma": float(obs.min() / rms), "field_arcsec": obs.shape[0] * abs(ho["CDELT1"]) * 3600.0}
    print(f"  {tag}: {rec['wall_s']:.1f} s  (" + ", ".join(f"{k} {v:.1f}" for k, v in s["timings_s"].items())
          + ")", flush=True)
    return rec


def sky_contrast_profile(sky, pix_arcsec, dpc, r_max_au, dr_au=RING_AU):
    """Arm/interarm ratio of a face-on sky model against radius: in rings dr_au wide, the 90th over the
    10th percentile of the pixel values (robust to the few brightest/faintest pixels). NaN where a ring
    holds fewer than 16 pixels or its 10th percentile is not positive."""
    n = sky.shape[0]
    c = (n - 1) / 2.0  # the star (rt.make_camera / rt.thin)
    y, x = np.indices(sky.shape)
    r_au = np.hypot(x - c, y - c) * pix_arcsec * dpc
    edges = np.arange(0.0, r_max_au * (1.0 - 1e-6), dr_au)  # whole rings inside the disc edge only
    mid = 0.5 * (edges[1:] + edges[:-1])
    ratio = np.full(mid.size, np.nan)
    idx = np.digitize(r_au.ravel(), edges) - 1
    v = sky.ravel()
    order = np.argsort(idx, kind="stable")
    bounds = np.searchsorted(idx[order], np.arange(mid.size + 1))
    for k in range(mid.size):
        vals = v[order[bounds[k]:bounds[k + 1]]]
        if vals.size >= 16:
            lo, hi = np.percentile(vals, [10.0, 90.0])
            if lo > 0:
                ratio[k] = hi / lo
    return mid, ratio


# ------------------------------------------------------------------------------------------ plotting
def _panel(ax, fig, rec, band, dpc, stretch, label):
    from matplotlib.colors import AsinhNorm
    from matplotlib.patches import Ellipse

    if rec is None or "error" in rec or band not in rec.get("_images", {}):
        ax.text(0.5, 0.5, "run failed" if rec is not None and "error" in rec else "not run", ha="center",
                va="center", transform=ax.transAxes)
        ax.set_title(label, fontsize=8)
        return
    im, o = rec["_images"][band], rec["observations"][band]
    img, pix = im["obs"], im["obs_pix"]
    n = img.shape[0]
    h = n * pix / 2
    ext = (h, -h, -h, h)
    rms = o["rms_jy_beam"]
    half = ZOOM * rec["disc"]["r_edge_au"] / dpc
    # colours from the zoomed field; negatives clipped at -VMIN_SIGMA sigma (the CLEAN bowls and, at
    # 680 GHz and 50 pc, the resolved r < r_in cavity reach -100 sigma and would wash out the scale)
    c = (n - 1) / 2.0
    w = int(min(c, np.ceil(half / pix)))
    zoom = img[int(c) - w:int(c) + w + 2, int(c) - w:int(c) + w + 2]
    vmax = float(zoom.max())
    vmin = max(float(zoom.min()), -VMIN_SIGMA * rms)
    kw = dict(norm=AsinhNorm(linear_width=3 * rms * 1e3, vmin=vmin * 1e3, vmax=vmax * 1e3)) if stretch == "asinh" \
        else dict(vmin=vmin * 1e3, vmax=vmax * 1e3)
    art = ax.imshow(img * 1e3, origin="lower", extent=ext, cmap="inferno", interpolation="nearest", **kw)
    cb = fig.colorbar(art, ax=ax, fraction=0.046, pad=0.02, extend="min" if zoom.min() < vmin else "neither")
    cb.ax.tick_params(labelsize=6)
    cb.set_label("mJy/beam", fontsize=6)
    if stretch == "asinh":  # ticks at 0, 3, 30, 300 ... sigma
        ticks = [0.0] + [k * rms * 1e3 for k in (3, 30, 300, 3000) if k * rms < vmax]
        cb.set_ticks(ticks)
        cb.set_ticklabels([f"{t:.2g}" for t in ticks])
        cb.set_label("mJy/beam (ticks: 0, 3, 30, 300σ)", fontsize=6)
    lev = pipeline._contour_levels(float(img.max()), rms)
    if lev:
        ax.contour(img * 1e3, levels=np.array(lev) * 1e3, colors="w", linewidths=0.4, origin="lower", extent=ext)
    ax.set_xlim(half, -half)
    ax.set_ylim(-half, half)
    bmaj, bmin = o["beam_arcsec"]
    k = max(1.0, np.ceil(BEAM_MIN_FRAC * 2 * half / bmaj))
    xy = (0.82 * half, -0.82 * half)
    ax.add_patch(Ellipse(xy, k * bmin, k * bmaj, angle=-o["beam_pa_deg"], facecolor="c", edgecolor="w", lw=0.5))
    if k > 1:
        ax.text(xy[0] - 0.1 * half, xy[1], f"beam ×{k:.0f}", color="c", fontsize=6, va="center", ha="left")
    ax.tick_params(labelsize=6)
    ax.set_title(panel_title(label, o), fontsize=7)


def panel_title(label, o) -> str:
    """Three lines: the scene; the oracle upper bound (S/N_spiral, p, peak/sigma, arm check); the blind
    search and the verdict an observer could claim."""
    p = o["p_detect_spiral"]
    chk = o["spiral_check_noisy"]
    return (f"{label}\noracle (upper bound): S/N$_{{sp}}$ {o['snr_spiral']:.3g}, p {('-' if p is None else f'{p:.2f}')}, "
            f"peak/σ {o['peak_snr']:.3g}, arms {'yes' if chk['detected'] else 'no'}\n"
            + _join_short(blind_short(o.get('blind')), f"→ {observer_claim(o)}"))


def _join_short(a, b, width=64):
    """a and b on one title line, or on two where together they would overflow a panel."""
    return f"{a} {b}" if len(a) + len(b) < width else f"{a}\n{b}"


def plot_fig6_9(recs, path, stretch):
    import matplotlib.pyplot as plt

    rows = [(d, b) for d in DISTANCES for b in BANDS]
    fig, ax = plt.subplots(len(rows), len(MDOTS), figsize=(11.5, 3.35 * len(rows)), squeeze=False)
    for r, (d, f) in enumerate(rows):
        for c, mdot in enumerate(MDOTS):
            rec = recs.get((mdot, d, BANDS, False))
            _panel(ax[r, c], fig, rec, f"{f:g}GHz", d, stretch, f"Ṁ {mdot:.2g} M☉/yr, {d:g} pc, {f:g} GHz")
            if c == 0:
                ax[r, c].set_ylabel("ΔDec [arcsec]", fontsize=7)
            if r == len(rows) - 1:
                ax[r, c].set_xlabel("ΔRA [arcsec]", fontsize=7)
    fig.suptitle("Hall et al. (2016) Fig. 6.9 remade: R = 100 au, m = 10, well-mixed dust, C40-8 1 h, "
                 f"50 vs 140 pc (sgdisc fidelity {_fid(recs)}; white contours: 3σ multiples)\n{BLIND_NOTE}", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.965))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_fig7_1(recs, path, stretch, row3):
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    fig, ax = plt.subplots(3, len(MDOTS), figsize=(11.5, 10.4), squeeze=False)
    band = "220GHz"
    for c, mdot in enumerate(MDOTS):
        mixed, trap = recs.get((mdot, 140.0, (220.0,), False)), recs.get((mdot, 140.0, (220.0,), True))
        for r, (rec, lab) in enumerate(((mixed, "well-mixed"), (trap, "Stokes-trapped"))):
            _panel(ax[r, c], fig, rec, band, 140.0, stretch, f"Ṁ {mdot:.2g} M☉/yr, {lab}, 140 pc, 220 GHz")
            if c == 0:
                ax[r, c].set_ylabel("ΔDec [arcsec]", fontsize=7)
        a = ax[2, c]
        ok = all(x is not None and "error" not in x for x in (mixed, trap))
        if not ok:
            a.text(0.5, 0.5, "run missing", ha="center", va="center", transform=a.transAxes)
            continue
        if row3 == "diff":
            sm, st = mixed["_images"][band], trap["_images"][band]
            if sm["sky"].shape != st["sky"].shape or not np.isclose(sm["sky_pix"], st["sky_pix"]):
                a.text(0.5, 0.5, "sky grids differ", ha="center", va="center", transform=a.transAxes)
                continue
            pix_sr = (sm["sky_pix"] / 206264.806) ** 2
            dif = (st["sky"] - sm["sky"]) / pix_sr * 1e-6  # MJy/sr
            n = dif.shape[0]
            h = n * sm["sky_pix"] / 2
            v = float(np.percentile(np.abs(dif), 99.5))
            art = a.imshow(dif, origin="lower", extent=(h, -h, -h, h), cmap="RdBu_r", vmin=-v, vmax=v)
            cb = fig.colorbar(art, ax=a, fraction=0.046, pad=0.02)
            cb.ax.tick_params(labelsize=6)
            cb.set_label("MJy/sr", fontsize=6)
            half = ZOOM * mixed["disc"]["r_edge_au"] / 140.0
            a.set_xlim(half, -half)
            a.set_ylim(-half, half)
            a.set_xlabel("ΔRA [arcsec]", fontsize=7)
            a.set_title(f"Ṁ {mdot:.2g}: sky model, trapped − mixed", fontsize=7)
        else:
            for rec, ls, lab in ((mixed, "--", "well-mixed"), (trap, "-", "trapped")):
                pr = rec["contrast_profile"]
                a.plot(pr["r_au"], np.array(pr["arm_interarm"], dtype=float), ls, color="k" if ls == "-" else "0.45", lw=1.1, label=lab)
            a.axhline(1.0, color="0.7", lw=0.5)
            a.set_yscale("log")
            top = max(3.0, 1.3 * max(np.nanmax(np.array(x["contrast_profile"]["arm_interarm"], float))
                                     for x in (mixed, trap)))
            a.set_ylim(0.9, top)
            ticks = [t for t in (1, 2, 5, 10, 20, 50, 100) if t <= top]
            a.set_yticks(ticks)
            a.set_yticklabels([str(t) for t in ticks])
            a.yaxis.set_minor_formatter(NullFormatter())
            a.set_xlabel("R [au]", fontsize=7)
            a.set_xlim(0, mixed["disc"]["r_edge_au"] * 1.02)
            a.legend(fontsize=6, frameon=False)
            a.set_title(f"Ṁ {mdot:.2g}: sky model (220 GHz), arm/interarm ratio\n"
                        f"(90th/10th percentile per {RING_AU:g} au ring)", fontsize=7)
            if c == 0:
                a.set_ylabel("arm / interarm intensity", fontsize=7)
        a.tick_params(labelsize=6)
    fig.suptitle("Hall (2018) Fig. 7.1 remade: well-mixed vs Stokes-trapped dust, R = 100 au, m = 10, 140 pc, "
                 f"220 GHz, C40-8 1 h (sgdisc fidelity {_fid(recs)}; white contours: 3σ multiples)\n{BLIND_NOTE}",
                 fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.965))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fid(recs):
    return ", ".join(sorted({r["fidelity"] for r in recs.values()}))


# ------------------------------------------------------------------------------------------- main
def add_run_args(ap):
    """--runs (keep the run folders; reuse them) and the blind search's sample sizes."""
    ap.add_argument("--runs", type=pathlib.Path, default=None,
                    help="keep each run's folder here (summary.json, FITS); a run already there with the same "
                         "config is read back, not repeated (default: a temporary folder)")
    ap.add_argument("--n-null", type=int, default=None, help="[detect] n_null override (default: the config's, 200)")
    ap.add_argument("--n-real", type=int, default=None, help="[detect] n_real override (default: the config's, 100)")
    ap.add_argument("--reuse-any-blind-size", action="store_true",
                    help="with --runs: read back a kept run whose config differs only in n_null / n_real (the "
                         "n_null / n_real overrides then apply to the runs still to do; each row shows its sizes)")


def detect_overrides(args):
    return {k: v for k, v in (("n_null", args.n_null), ("n_real", args.n_real)) if v is not None}


def runs_dir(path):
    """A context manager yielding the folder the runs go to: ``path`` (created) or a temporary one."""
    import contextlib

    if path is None:
        return tempfile.TemporaryDirectory()
    path.mkdir(parents=True, exist_ok=True)
    return contextlib.nullcontext(str(path))


def _rows(recs, keys):
    out = []
    for key in keys:
        rec = recs.get(key)
        if rec is None or "error" in rec:
            continue
        for band, o in rec["observations"].items():
            out.append({"mdot": rec["mdot"], "distance_pc": rec["distance_pc"], "band": band, "dust": rec["dust"],
                        "run": rec["tag"],
                        "paper_verdict": paper_verdict(rec["mdot"], rec["distance_pc"], band, rec["dust"],
                                                       len(rec["freq_ghz"]) > 1),
                        **o, **blind_row(o)})
    return out


def _print_table(rows):
    print(f"{'Mdot':>8s} {'d/pc':>5s} {'band':>7s} {'dust':>7s} {'mode':>4s} {'rms/uJy':>7s} {'peak/s':>6s} "
          f"{'paper':>17s} " + TABLE_HDR)
    for o in rows:
        print(f"{o['mdot']:8.2g} {o['distance_pc']:5g} {o['band']:>7s} {o['dust']:>7s} {o['mode']:>4s} "
              f"{o['rms_jy_beam'] * 1e6:7.3g} {o['peak_snr']:6.3g} {o['paper_verdict']:>17s} " + table_cells(o))


def _verdicts(recs):
    """The paper's qualitative verdicts beside sgdisc's: the oracle's (upper bound: detected where p >= 0.5
    or the arm check says yes; "sgdisc", "agrees") and the blind search's (what an observer could claim:
    detected where FAP <= 1.35e-3 in this observation; "blind", "blind_agrees")."""
    out = []

    def obs(key, band="220GHz"):
        rec = recs.get(key)
        return None if rec is None or "error" in rec else rec["observations"].get(band)

    def word(o):
        p = o["p_detect_spiral"]
        det = (p is not None and p >= 0.5) or o["spiral_check_noisy"]["detected"]
        return det, (f"S/N_spiral {o['snr_spiral']:.3g}, p {('-' if p is None else f'{p:.2f}')}, arm check "
                     f"{'yes' if o['spiral_check_noisy']['detected'] else 'no'}")

    def bword(o):
        b = o.get("blind")
        det = bool(b is not None and b.get("detected"))
        return det, blind_short(b).replace("blind: ", "") + (
            "" if b is None or b.get("statistic") is None else f", statistic {b['statistic']:.3g}")

    o50 = obs((2.8e-7, 50.0, BANDS, False))
    if o50 is not None:
        det, txt = word(o50)
        bdet, btxt = bword(o50)
        o140 = obs((2.8e-7, 140.0, BANDS, False))
        extra = f" (140 pc: {word(o140)[1]})" if o140 is not None else ""
        bextra = f" (140 pc: {bword(o140)[1]})" if o140 is not None else ""
        out.append({"paper": "Hall et al. 2016: at 50 pc the 2.8e-7 disc's spirals are detectable at 220 GHz",
                    "sgdisc": txt + extra, "agrees": bool(det), "blind": btxt + bextra, "blind_agrees": bdet})
    om, ot = obs((5e-8, 140.0, (220.0,), False)), obs((5e-8, 140.0, (220.0,), True))
    if om is not None and ot is not None:
        dm, tm = word(om)
        dt, tt = word(ot)
        bm, btm = bword(om)
        bt, btt = bword(ot)
        out.append({"paper": "Hall 2018: Stokes trapping makes the 5e-8 disc's spirals detectable at 220 GHz (140 pc)",
                    "sgdisc": f"mixed: {tm}; trapped: {tt}; S/N ratio {ot['snr_spiral'] / max(om['snr_spiral'], 1e-30):.3g}",
                    "agrees": bool(dt and not dm), "partly": bool(dt or ot["snr_spiral"] > om["snr_spiral"]),
                    "blind": f"mixed: {btm}; trapped: {btt}", "blind_agrees": bool(bt and not bm),
                    "blind_partly": False, "blind_note": "the mixed disc is detected too" if bm and bt else None})
    for m in MDOTS:  # Hall et al. 2016 (Fig. 6.8): at 140 pc the spirals are more detectable at 680 than 220 GHz
        rec = recs.get((m, 140.0, BANDS, False))
        if rec is None or "error" in rec:
            continue
        a, b = rec["observations"]["220GHz"], rec["observations"]["680GHz"]
        ba, bb = a.get("blind") or {}, b.get("blind") or {}
        out.append({"paper": f"Hall et al. 2016: at 140 pc the {m:.2g} disc's spirals are more detectable at 680 than "
                             f"at 220 GHz",
                    "sgdisc": f"680 GHz: {word(b)[1]}; 220 GHz: {word(a)[1]}",
                    "agrees": bool(b["snr_spiral"] > a["snr_spiral"]),
                    "blind": f"680 GHz: {bword(b)[1]}; 220 GHz: {bword(a)[1]}",
                    # both bands detected at the FAP floor cannot be ranked by FAP: "partly" (both detectable)
                    "blind_agrees": bool(bb.get("detected") and (not ba.get("detected") or (
                        (bb.get("p_detected") or 0) > (ba.get("p_detected") or 0)))),
                    "blind_partly": bool(bb.get("detected")),
                    "blind_note": "680 GHz detected, but not more than 220 GHz" if bb.get("detected") else None})
    return out


def verdict_state(v, blind=False) -> str:
    k = "blind_" if blind else ""
    note = v.get(f"{k}note")
    return ("agrees" if v[f"{k}agrees"] else ("partly agrees" if v.get(f"{k}partly") else "DISAGREES")) + (
        f" ({note})" if note else "")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fig", choices=("6.9", "7.1", "both"), default="both")
    ap.add_argument("--fidelity", choices=pipeline.FIDELITIES, default="auto")
    ap.add_argument("--row3", choices=("contrast", "diff"), default="contrast",
                    help="Fig. 7.1's third row: sky-model arm/interarm ratio profiles, or trapped-minus-mixed sky")
    ap.add_argument("--stretch", choices=("linear", "asinh"), default="linear",
                    help="colour stretch of the observed images (linear as in detect_fig6_8)")
    ap.add_argument("--cache", type=pathlib.Path, default=None,
                    help="development aid: a pickle of the run records; runs found there are not repeated")
    add_run_args(ap)
    args = ap.parse_args()
    detect = detect_overrides(args)
    jobs = []
    if args.fig in ("6.9", "both"):
        jobs += [(m, d, BANDS, False) for d in (140.0, 50.0) for m in MDOTS]
    if args.fig in ("7.1", "both"):
        jobs += [(m, 140.0, (220.0,), t) for t in (False, True) for m in MDOTS]
    print(f"{len(jobs)} pipeline.run calls, fidelity {args.fidelity}", flush=True)
    recs = {}
    if args.cache is not None and args.cache.exists():
        import pickle

        cached = pickle.loads(args.cache.read_bytes())
        recs = {k: v for k, v in cached.items() if k in jobs and v["fidelity"] == args.fidelity and "error" not in v}
        print(f"  {len(recs)} runs from {args.cache}", flush=True)
    t_all = time.perf_counter()
    with runs_dir(args.runs) as tmp:
        for job in jobs:
            if job not in recs:
                recs[job] = one_run(*job, args.fidelity, tmp, detect, args.reuse_any_blind_size)
    t_total = time.perf_counter() - t_all
    if args.cache is not None:
        import pickle

        args.cache.write_bytes(pickle.dumps(recs))
    for key, rec in recs.items():  # Fig. 7.1: contrast profiles of the 220 GHz sky models
        if key[2] == (220.0,) and "error" not in rec:
            im = rec["_images"]["220GHz"]
            r, q = sky_contrast_profile(im["sky"], im["sky_pix"], key[1], rec["disc"]["r_edge_au"])
            rec["contrast_profile"] = {"r_au": r.tolist(), "arm_interarm": [None if not np.isfinite(x) else float(x)
                                                                          for x in q]}
            ok = np.isfinite(q) & (r > 10.0)
            rec["contrast_median_r_gt_10au"] = float(np.median(q[ok])) if np.any(ok) else None
    figs = {}
    if args.fig in ("6.9", "both"):
        figs["fig6_9"] = [(m, d, BANDS, False) for d in DISTANCES for m in MDOTS]
    if args.fig in ("7.1", "both"):
        figs["fig7_1"] = [(m, 140.0, (220.0,), t) for t in (False, True) for m in MDOTS]
    for name, keys in figs.items():
        print(f"\n{name}:")
        _print_table(_rows(recs, keys))
    walls = [recs[j].get("wall_s") or 0.0 for j in jobs]
    n_back = sum(bool(recs[j].get("run_info", {}).get("reused")) for j in jobs)
    print(f"\nwall time: {sum(walls):.0f} s summed over the {len(jobs)} runs ({n_back} read back from --runs); "
          f"this invocation {t_total:.0f} s")
    for m in MDOTS:  # the same disc imaged with and without the 680 GHz band (finer camera pixel)
        a, b = recs.get((m, 140.0, BANDS, False)), recs.get((m, 140.0, (220.0,), False))
        if a is not None and b is not None and "error" not in a and "error" not in b:
            sa, sb = a["observations"]["220GHz"]["snr_spiral"], b["observations"]["220GHz"]["snr_spiral"]
            print(f"  consistency: Mdot {m:.2g} 140 pc 220 GHz S/N_spiral {sa:.3g} (run with 220+680) vs {sb:.3g} "
                  f"(220 only)")
    for key in jobs:
        rec = recs[key]
        if rec.get("contrast_median_r_gt_10au") is not None:
            print(f"  {rec['tag']}: sky arm/interarm ratio, median over R > 10 au: {rec['contrast_median_r_gt_10au']:.3g}")
    verdicts = _verdicts(recs)
    print("\nPaper verdicts vs sgdisc:")
    for v in verdicts:
        print(f"  {v['paper']}\n    sgdisc oracle [upper bound]: {v['sgdisc']} -> {verdict_state(v)}"
              f"\n    sgdisc blind [observer]: {v['blind']} -> {verdict_state(v, blind=True)}")
    (ROOT / "figures").mkdir(exist_ok=True)
    out_json = ROOT / "figures" / "detect_paper_figures.json"
    doc = {}
    if args.fig != "both" and out_json.exists():  # keep the other figure's entry when only one is rerun
        try:
            doc = {k: v for k, v in json.loads(out_json.read_text()).items()
                   if k in ("fig6_9", "fig7_1", "verdicts")}
        except (json.JSONDecodeError, AttributeError):
            doc = {}
    for name, keys in figs.items():
        doc[name] = {"fidelity": args.fidelity, "wall_s": sum(recs[k]["wall_s"] for k in keys),
                     "blind_overrides": detect or None,  # [detect] n_null / n_real if cut (default 200 / 100)
                     "blind_cut_runs": {f"{recs[k]['tag']} {b}": [o["blind"]["n_null"], o["blind"]["n_real"]]
                                        for k in keys if "error" not in recs[k]
                                        for b, o in recs[k]["observations"].items() if o.get("blind") and
                                        (o["blind"]["n_null"], o["blind"]["n_real"]) != DEFAULT_BLIND_SIZES},
                     "table": _rows(recs, keys),
                     "runs": [{k: v for k, v in recs[j].items() if not k.startswith("_")} for j in keys]}
    old_v = [v for v in doc.get("verdicts", []) if v.get("paper") not in {w["paper"] for w in verdicts}]
    doc["verdicts"] = old_v + verdicts
    doc["last_invocation"] = {"fig": args.fig, "fidelity": args.fidelity, "total_wall_s": t_total,
                              "n_runs": len(jobs)}
    out_json.write_text(json.dumps(doc, indent=1, default=pipeline._json_default))
    import matplotlib

    matplotlib.use("Agg")
    written = [str(out_json.relative_to(ROOT))]
    if args.fig in ("6.9", "both"):
        p = ROOT / "figures" / "detect_fig6_9.png"
        plot_fig6_9(recs, p, args.stretch)
        written.append(str(p.relative_to(ROOT)))
    if args.fig in ("7.1", "both"):
        p = ROOT / "figures" / "detect_fig7_1.png"
        plot_fig7_1(recs, p, args.stretch, args.row3)
        written.append(str(p.relative_to(ROOT)))
    print("wrote " + ", ".join(written))


if __name__ == "__main__":
    main()
