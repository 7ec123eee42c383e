"""The whole `sgdisc fit` command on data sgdisc did not make (tests/data/othercode: Hyperion
temperatures and images, CASA simobserve visibilities), as a user would run it: one scene TOML per
case (the truth's star, distance, frequency and m; the start 0.5 dex and 30 % off the truth, as
experiments/othercode_fit.py), `[fit] temperature = "monte-carlo"` (the Monte Carlo outer loop,
sgdisc.fit_mc) and `preset_systematic = true`. Each command runs in its own process with a fresh
compilation cache (cold); its wall time, CPU time (user + system) and peak memory (the child's max
RSS) are recorded with the 1-min load average. Prints a table, writes experiments/othercode_cli.json (rows merged by case,
preset, correction and n_sub) and figures/othercode_cli.png.

    python3 experiments/othercode_cli.py [--cases C D A] [--presets physical hall2016]
                                         [--packets 100000] [--outer 4] [--starts 2] [--warm]
                                         [--correction image] [--n-sub 3]

--warm: reuse one compilation cache across the commands (the second call of a shape is warm).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "othercode"
OUT = ROOT / "experiments" / "othercode_cli.json"

WRAP = ("import resource, subprocess, sys; r = subprocess.run(sys.argv[1:]); u = resource.getrusage(resource.RUSAGE_CHILDREN); "
        "print('MAXRSS_KB', u.ru_maxrss, 'CPU_S', u.ru_utime + u.ru_stime, flush=True); sys.exit(r.returncode)")


def scene_toml(truth: dict, preset: str, packets: int, outer: int, starts: int, correction: str = "image",
               n_sub: int = 3) -> str:
    """The scene a user would write for this observation: the truth's fixed parameters, a start
    0.5 dex and 30 % off, face-on (PA sets the spiral phase), the Monte Carlo loop on."""
    st = truth["star"]
    acc = "false" if truth["heating"] == "star" else "true"
    return f"""# experiments/othercode_cli.py: case {truth['case']} fitted with preset {preset}
[star]
mass_msun = {st['mass_msun']}
radius_rsun = {st['radius_rsun']}
teff_k = {st['teff_k']}

[disc]
mdot_msun_yr = {truth['mdot_msun_yr'] * 10 ** -0.5:.6g}
r_out_au = {0.7 * truth['r_out_au']:.6g}
preset = "{preset}"

[spiral]
m = {int(truth['m'])}
a_au = {truth['spiral']['a_au']}
b = {truth['spiral']['b']}

[scene]
freq_ghz = [{truth['freq_ghz']}]
distance_pc = {truth['dpc']}
inclination_deg = 0.0
pa_deg = 30.0

[fit]
free = ["log_mdot", "r_out_au", "pa_deg", "dx_arcsec", "dy_arcsec"]
n_starts = {starts}
r_out_max_au = {2.0 * truth['r_out_au']:.6g}
temperature = "monte-carlo"
mc_packets = {packets}
mc_outer = {outer}
mc_accretion_heating = {acc}
mc_correction = "{correction}"
n_sub = {int(n_sub)}
preset_systematic = true
"""


def run_one(case: str, preset: str, packets: int, outer: int, starts: int, cache: str, correction: str = "image",
            n_sub: int = 3) -> dict:
    truth = json.loads((DATA / f"case_{case}" / "truth.json").read_text())
    work = pathlib.Path(tempfile.mkdtemp(prefix=f"oc_cli_{case}_{preset}_"))
    (work / "scene.toml").write_text(scene_toml(truth, preset, packets, outer, starts, correction, n_sub))
    argv = ["sgdisc", "fit", "--uv", str(DATA / f"case_{case}" / "vis.uvfits"), "--config", str(work / "scene.toml"),
            "--out", str(work / "fit")]
    env = {**os.environ, "SGDISC_JAX_CACHE": cache}
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", WRAP, *argv], env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    load1 = os.getloadavg()[0]
    print(p.stdout, flush=True)
    if p.returncode != 0:
        print(p.stderr[-3000:], flush=True)
        raise SystemExit(f"case {case} {preset}: sgdisc fit exited {p.returncode}")
    stat = next(ln.split() for ln in p.stdout.splitlines() if ln.startswith("MAXRSS_KB"))
    maxrss, cpu = int(stat[1]), (float(stat[3]) if len(stat) > 3 else float("nan"))
    s = json.loads((work / "fit" / "fit.json").read_text())
    lm0, r0 = math.log10(truth["mdot_msun_yr"]), truth["r_out_au"]
    b = s["best"]["params"]
    loop = s.get("mc_loop", {})
    eb = loop.get("error_budget", {})
    ps = s.get("preset_systematic", {})
    return dict(case=case, preset=preset, truth_preset=truth.get("preset", "physical"), correction=correction, n_sub=n_sub, packets=packets, outer=outer,
                starts=starts, wall_s=wall, cpu_s=cpu, peak_rss_gb=maxrss / 2**20, load_start=load0, load_end=load1,
                n_vis=s["inputs"]["n_data"] // 2, truth={"log_mdot": lm0, "r_out_au": r0},
                thin={"dlog_mdot": s["thin_best"]["params"]["log_mdot"] - lm0,
                      "dr_out_rel": s["thin_best"]["params"]["r_out_au"] / r0 - 1.0},
                dlog_mdot=b["log_mdot"] - lm0, dr_out_rel=b["r_out_au"] / r0 - 1.0, params=b,
                chi2_reduced=s["best"]["gof"]["chi2_reduced"], converged=loop.get("converged"),
                stop_reason=loop.get("stop_reason"), n_iterations=len(loop.get("history", [])) - 1,
                loop_wall_s=loop.get("wall_s"), error_budget=eb, model_discrepancy=loop.get("model_discrepancy"),
                preset_shift_log_mdot=ps.get("shift", {}).get("log_mdot"), preset_other=ps.get("other_preset"),
                history=[{k: h[k] for k in ("k", "chi2_reduced", "dlog_mdot", "full_seconds", "fit_seconds")}
                         | {"log_mdot": h["params"]["log_mdot"], "r_out_au": h["params"]["r_out_au"]}
                         for h in loop.get("history", [])],
                timings=s.get("timings_s"))


def print_rows(rows):
    print("case  preset     data's   thin dlogMdot  loop dlogMdot  +- total (stat / MC / loop / model)        "
          "dR_out   chi2/dof  iters  conv   preset shift  wall    CPU     peak RSS  load")
    for r in rows:
        e = r["error_budget"].get("log_mdot", {})
        print(f"  {r['case']}   {r['preset']:9s}  {r['truth_preset']:9s} {r['thin']['dlog_mdot']:+.3f}        "
              f"{r['dlog_mdot']:+.3f}       +- {e.get('total', float('nan')):.3f} ({e.get('statistical', 0):.4f} / "
              f"{e.get('monte_carlo', 0):.4f} / {e.get('loop', 0):.4f} / {e.get('model', 0):.3f})   "
              f"{100 * r['dr_out_rel']:+5.1f} %  {r['chi2_reduced']:7.3f}   {r['n_iterations']}     "
              f"{str(r['converged']):5s}  {r['preset_shift_log_mdot'] or float('nan'):+.3f}       {r['wall_s']:5.0f} s  "
              f"{r.get('cpu_s', float('nan')):5.0f} s  {r['peak_rss_gb']:.2f} GB   {r['load_start']:.1f}-{r['load_end']:.1f}")


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sgdisc.fit_mc import model_discrepancy

    rec = model_discrepancy("physical", "image")
    sm = rec["sigma"]["log_mdot"] if rec else 0.0
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.8))
    for i, r in enumerate(rows):
        e = r["error_budget"].get("log_mdot", {})
        s = math.sqrt(e.get("statistical", 0) ** 2 + e.get("monte_carlo", 0) ** 2 + e.get("loop", 0) ** 2)
        ax[0].errorbar([i], [r["dlog_mdot"]], yerr=[math.hypot(s, sm)], fmt="o", color=f"C{i}", capsize=5, lw=1)
        ax[0].errorbar([i], [r["dlog_mdot"]], yerr=[s], fmt="o", color=f"C{i}", capsize=0, lw=3)
        ax[0].plot([i], [r["thin"]["dlog_mdot"]], "x", color="0.5")
        ax[1].bar([i - 0.2], [r["wall_s"] / 60.0], width=0.4, color="C0" if r["wall_s"] <= 600 else "C3",
                  label="wall" if i == 0 else None)
        if math.isfinite(r.get("cpu_s", float("nan"))):
            ax[1].bar([i + 0.2], [r["cpu_s"] / 60.0], width=0.4, color="0.6", label="CPU" if i == 1 else None)
        ax[1].text(i - 0.2, r["wall_s"] / 60.0, f"load {r['load_start']:.0f}-{r['load_end']:.0f}", ha="center",
                   va="bottom", fontsize=7)
    for a in ax:
        a.set_xticks(range(len(rows)))
        a.set_xticklabels([f"{r['case']}\n{r['preset']}" + ("" if r.get("correction", "image") == "image" else
                                                            f"\n{r['correction']}") + ("" if r.get("n_sub", 3) == 3 else f"\nn_sub {r['n_sub']}")
                           for r in rows], fontsize=8)
    ax[0].axhspan(-0.15, 0.15, color="g", alpha=0.15)
    ax[0].axhline(0, color="k", lw=0.8)
    ax[0].set_ylabel("log Ṁ: fit − truth [dex]")
    ax[0].set_title("loop ± stat/MC/loop (thick), + model term (thin); x: thin fit alone", fontsize=8)
    ax[1].axhline(10, color="k", ls="--", lw=0.8)
    ax[1].set_ylabel("whole `sgdisc fit` [min]")
    ax[1].legend(fontsize=7)
    fig.suptitle("`sgdisc fit --uv` with the Monte Carlo loop on Hyperion + CASA data (tests/data/othercode)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=["C", "D", "A"])
    ap.add_argument("--presets", nargs="+", default=["physical", "hall2016"])
    ap.add_argument("--packets", type=int, default=100_000)
    ap.add_argument("--outer", type=int, default=4)
    ap.add_argument("--starts", type=int, default=2)
    ap.add_argument("--warm", action="store_true", help="one compilation cache for all commands")
    ap.add_argument("--correction", default="image", choices=["image", "t_table", "both"], help="[fit] mc_correction")
    ap.add_argument("--n-sub", type=int, default=3, help="[fit] n_sub: sub-samples per model pixel and side")
    a = ap.parse_args(argv)
    shared = tempfile.mkdtemp(prefix="oc_cli_cache_")
    rows = []
    for case in a.cases:
        for preset in a.presets:
            cache = shared if a.warm else tempfile.mkdtemp(prefix="oc_cli_cache_")
            print(f"== case {case}, preset {preset}, correction {a.correction}", flush=True)
            r = run_one(case, preset, a.packets, a.outer, a.starts, cache, a.correction, a.n_sub)
            rows.append(r)
            print_rows([r])
            old = json.loads(OUT.read_text()) if OUT.exists() else []
            def key(x):
                return x["case"], x["preset"], x.get("correction", "image"), x.get("n_sub", 3)

            keys = {key(x) for x in rows}
            merged = sorted([x for x in old if key(x) not in keys] + rows, key=key)
            OUT.write_text(json.dumps(merged, indent=1, default=float))
            plot(merged, ROOT / "figures" / "othercode_cli.png")
    print_rows(rows)
    return rows


if __name__ == "__main__":
    main()
