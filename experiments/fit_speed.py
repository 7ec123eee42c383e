"""The uv fit's cost, direct NUFFT chi^2 (fit.UVLoss) against the gridded one (fit.GriddedUVLoss;
docs/fit.md "Fits in minutes: the gridded chi^2"), on CASA visibilities of a disc sgdisc did not
make (tests/data/othercode/case_A, 46 800 rows) and on a 3e5-visibility set made from it (its uv
points rotated by k x 3 deg, k = 0..5, as a longer track would; the visibilities the thin model's at
the case's truth plus the case's noise), and "A8": CASA's simobserve of case A's sky with the
long-baseline C40-8 array, 1 h in 10 s integrations (280 800 rows; experiments/fit_speed_data.py,
in $OTHERCODE_WORK/case_A8), whose model grid is 270^2 instead of 48^2 (the direct loss is left
out there unless --losses names it). Free: log_mdot, r_out_au, pa_deg, dx, dy at m = 10.

Per set and loss: setup [s], forward chi^2 and value_and_grad [ms, warm, best of 3 means of 5],
their ratio, chi^2 agreement with the direct sum at the start, and one optimiser start (Levenberg-
Marquardt: optimistix's on the residuals for the direct loss, the normal-equation LM for the gridded)
cold (compile included) and warm, its steps, and where it lands against the direct optimum in
units of the direct Laplace sigma. The gridded LM runs twice: with Jacobian reuse (fit.LM_REUSE_RHO,
the default) and with a new Jacobian at every accepted step (the reference), with the number of
Jacobians of each and the shift between their optima in sigma. --grid-check: on a set, the
optimum's shift (one Gauss-Newton step from the reference optimum) and the chi^2 change for model
grids of pixel lambda/(K B_max) and n_sub sub-samples per side, against the default grid;
--grid-flux: the model's total flux on such grids for othercode cases (e.g. C).
--cli: `sgdisc fit --uv` on A8 with a one-start scene (written to $OTHERCODE_WORK/case_A8), cold
(an empty compilation cache) and warm (the same cache again). Every time is printed with the
machine's 1-min load average (2 shared cores). Writes figures/fit_speed.png and
experiments/fit_speed.json (the (set, loss) pairs run now replace their old rows).

    python3 experiments/fit_speed.py [--sets A A6 A8] [--losses direct gridded] [--profile]
                                     [--grid-check A8] [--grid-flux C] [--cli]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import othercode_fit as oc  # noqa: E402
from fit_recovery import timeit  # noqa: E402

from sgdisc import fit  # noqa: E402

WORK = pathlib.Path(os.environ.get("OTHERCODE_WORK", ROOT / "othercode_work"))
A8 = WORK / "case_A8"


def load() -> float:
    return round(os.getloadavg()[0], 2)


def timed(f, *a, n=5, reps=3):
    """Best of ``reps`` means of ``n`` warm calls [s] (fit_recovery.timeit)."""
    return timeit(f, *a, n=n, repeat=reps)


def replicated(data, truth, k=6, dpa_deg=3.0, seed=0):
    """k copies of the uv points, copy j rotated by j dpa_deg; the thin model's visibilities at the
    truth (m, R_out, Mdot of truth.json; PA 75 deg) plus Gaussian noise of the case's sigma."""
    prob = oc.problem(data, truth, "physical", "none")
    ang = np.radians(dpa_deg) * np.arange(k)
    u = np.concatenate([data.u * np.cos(a) - data.v * np.sin(a) for a in ang])
    v = np.concatenate([data.u * np.sin(a) + data.v * np.cos(a) for a in ang])
    sig = np.tile(data.sigma, k)
    big = fit.VisData(u, v, np.zeros(u.size, complex), sig, data.freq_ghz)
    p = prob.params(jnp.asarray(prob.z_init))
    p = {**p, "log_mdot": jnp.asarray(math.log10(truth["mdot_msun_yr"])), "r_out_au": jnp.asarray(truth["r_out_au"]),
         "pa_deg": jnp.asarray(75.0)}
    sky = prob.model.sky(p, float(truth["m"]))
    mv = np.asarray(fit.UVLoss(big, prob.model).model_vis(sky))
    rng = np.random.default_rng(seed)
    vis = mv + sig * (rng.standard_normal(u.size) + 1j * rng.standard_normal(u.size))
    return fit.VisData(u, v, vis, sig, data.freq_ghz)


def _start(runner, z, m):
    """One optimiser start, cold (compile included) then warm: (output, cold s, warm s, load)."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(runner(z, m))
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = jax.block_until_ready(runner(z, m))
    return out, cold, time.perf_counter() - t0, load()


def measure(name, data, truth, profile=False, kinds=("direct", "gridded")):
    m = float(truth["m"])
    rows = {}
    for kind in kinds:
        base = oc.problem(data, truth, "physical", "none")
        t0 = time.perf_counter()
        prob = fit.FitProblem(base.model, data, free=base.free, init=base.init,
                              specs={k: base.specs[k] for k in base.free}, uv_loss=kind)
        setup = time.perf_counter() - t0  # the loss's setup (the gridded: its two type-1 NUFFTs)
        z = jnp.asarray(prob.z_init)
        fwd = jax.jit(lambda t: prob.chi2(t, m))
        vg = jax.jit(jax.value_and_grad(lambda t: prob.chi2(t, m)))
        c0 = float(fwd(z))
        tf, tg = timed(fwd, z), timed(vg, z)
        lf = load()
        if kind == "gridded":  # Jacobian reuse (the default) and a new Jacobian at every accepted step
            runner = jax.jit(fit._lm_normal(prob, 1e-7, 1e-7, 200, with_jacobians=True))
            ref = jax.jit(fit._lm_normal(prob, 1e-7, 1e-7, 200, reuse_rho=None, with_jacobians=True))
            out_r, cold_r, warm_r, lw_r = _start(ref, z, m)
        else:
            runner = fit._make_solver(prob, "lm", 1e-7, 1e-7, 200)
        out, cold, warm, lw = _start(runner, z, m)
        zf = np.asarray(out[0])
        lap = fit.laplace(prob, zf, m)
        r = dict(set=name, loss=kind, n_vis=data.n_vis, npix=prob.model.grid.npix, n_sub=prob.model.grid.n_sub,
                 pixel_arcsec=prob.model.grid.pixel_arcsec, setup_s=setup, chi2_start=c0,
                 forward_ms=1e3 * tf, vg_ms=1e3 * tg, ratio=tg / tf, load_timing=lf, start_cold_s=cold,
                 start_warm_s=warm, load_start=lw, steps=int(out[2]), chi2_final=float(out[1]),
                 x=fit._phys(prob, zf), errors=lap["errors"])
        if kind == "gridded":
            zr = np.asarray(out_r[0])
            xr = fit._phys(prob, zr)
            r.update(jacobians=int(out[4]), lm_reference=dict(
                start_cold_s=cold_r, start_warm_s=warm_r, load_start=lw_r, steps=int(out_r[2]), jacobians=int(out_r[4]),
                chi2_final=float(out_r[1]), x=xr,
                shift_over_sigma={k: (r["x"][k] - xr[k]) / lap["errors"][k] for k in lap["errors"]}))
        if profile:
            sky = jax.jit(lambda t: prob.sky(t, m))
            jsky = jax.jit(jax.jacfwd(lambda t: prob.sky(t, m)))
            gn = jax.jit(lambda t: prob.gauss_newton(t, m))
            s = sky(z)
            r["profile_ms"] = {"sky": 1e3 * timed(sky, z, n=3), "loss(sky)": 1e3 * timed(jax.jit(prob.loss.chi2), s, n=3),
                               "jacfwd sky": 1e3 * timed(jsky, z, n=2, reps=2),
                               "gauss_newton (jac + H)": 1e3 * timed(gn, z, n=2, reps=2), "load": load()}
        rows[kind] = r
        print(f"{name:4s} {kind:8s} N_vis {data.n_vis:7d} grid {r['npix']}^2  setup {setup:6.2f} s  forward "
              f"{r['forward_ms']:8.2f} ms  v&g {r['vg_ms']:8.2f} ms  ratio {r['ratio']:5.2f} (load {lf})  start cold "
              f"{cold:7.1f} s warm {warm:7.1f} s, {r['steps']} steps (load {lw})  chi2 {r['chi2_final']:.10g}", flush=True)
        if kind == "gridded":
            q = r["lm_reference"]
            print(f"     LM with Jacobian reuse: {r['jacobians']} Jacobians; a new one at every accepted step: "
                  f"{q['jacobians']} Jacobians, {q['steps']} steps, cold {q['start_cold_s']:.1f} s warm "
                  f"{q['start_warm_s']:.1f} s (load {q['load_start']}), chi2 {q['chi2_final']:.10g}; optimum shift / sigma: "
                  + ", ".join(f"{k} {v:+.2e}" for k, v in q["shift_over_sigma"].items()), flush=True)
        if profile:
            print("     profile [ms]:", {k: round(v, 2) for k, v in r["profile_ms"].items()}, flush=True)
    if "direct" in rows and "gridded" in rows:
        d, g = rows["direct"], rows["gridded"]
        g["chi2_start_rel_diff"] = (g["chi2_start"] - d["chi2_start"]) / d["chi2_start"]
        g["chi2_final_rel_diff"] = (g["chi2_final"] - d["chi2_final"]) / d["chi2_final"]
        g["shift_over_sigma"] = {k: (g["x"][k] - d["x"][k]) / d["errors"][k] for k in d["errors"]}
        print(f"     chi2 gridded/direct - 1: at the start {g['chi2_start_rel_diff']:.2e}, at the optima "
              f"{g['chi2_final_rel_diff']:.2e}; optimum shift / sigma: "
              + ", ".join(f"{k} {v:+.2e}" for k, v in g["shift_over_sigma"].items()), flush=True)
    return list(rows.values())


def grid_check(name, data, truth, x_ref, settings=((3.0, 3), (2.2, 3), (4.0, 3), (3.0, 2), (3.0, 6), (6.0, 3))):
    """The model grid's effect on the fit: for each (K, n_sub), the model of pixel lambda/(K B_max)
    (the field of fit.ThinDiscModel.for_data) with n_sub^2 sub-samples per pixel, at the physical
    optimum x_ref of the first setting: chi^2 there, and the optimum's shift by one Gauss-Newton
    step, -H^-1 g, in units of the first setting's Laplace sigma."""
    m = float(truth["m"])
    base = oc.problem(data, truth, "physical", "none")
    field = 2.3 * 2.0 * truth["r_out_au"] / truth["dpc"] + 0.4  # oc.problem's r_out_max = 2 R_out
    rows, ref = [], None
    for K, ns in settings:
        mdl = _uv_grid_model(base.model, data, field, K, ns)
        npix, pix = mdl.grid.npix, mdl.grid.pixel_arcsec
        half = 0.25 * npix * pix
        specs = {"r_out_au": {"hi": 2.0 * truth["r_out_au"]}, "dx_arcsec": {"lo": -half, "hi": half},
                 "dy_arcsec": {"lo": -half, "hi": half}}
        prob = fit.FitProblem(mdl, data, free=base.free, init={**base.init, **{k: x_ref[k] for k in base.free}},
                              specs=specs, uv_loss="gridded")
        z = jnp.asarray(prob.z_init)
        t0 = time.perf_counter()
        c, g, H = [np.asarray(a) for a in jax.jit(lambda t: prob.gauss_newton(t, m))(z)]
        dt = time.perf_counter() - t0
        dz = -np.linalg.solve(H, g)
        jac = np.array([float(prob.specs[n].dx_dz(z[k])) for k, n in enumerate(prob.free)])
        sig = np.sqrt(np.diag(np.linalg.inv(H))) * np.abs(jac)
        row = dict(set=name, K=K, n_sub=ns, npix=npix, pixel_arcsec=pix, subsamples=(npix * ns) ** 2, chi2=float(c),
                   chi2_opt=float(c + g @ dz), dx=dict(zip(prob.free, (jac * dz).tolist())),
                   sigma=dict(zip(prob.free, sig.tolist())), s=dt, load=load())
        ref = ref or row
        row["shift_over_sigma"] = {k: (row["dx"][k] - ref["dx"][k]) / ref["sigma"][k] for k in prob.free}
        row["dchi2_opt"] = row["chi2_opt"] - ref["chi2_opt"]
        rows.append(row)
        print(f"{name} grid lambda/({K:g} B_max) x n_sub {ns}: {npix}^2 ({npix * ns}^2 sub-samples), chi2 at x_ref "
              f"{c - ref['chi2']:+9.1f}, at its optimum {row['dchi2_opt']:+9.1f} vs the first; shift / sigma "
              + " ".join(f"{k} {v:+.2f}" for k, v in row["shift_over_sigma"].items()) + f"  (load {row['load']})",
              flush=True)
    return rows


def _uv_grid_model(model, data, field_arcsec, K, n_sub):
    """``model`` on the uv model grid of pixel lambda/(K B_max) over ``field_arcsec`` (even FFT
    size, as fit.ThinDiscModel.for_data), n_sub x n_sub sub-samples per pixel."""
    import dataclasses

    from sgdisc.observe.beam import fft_size
    from sgdisc.rt import thin

    pix = float(np.degrees(1.0 / (K * data.qmax)) * 3600.0)
    npix = fft_size(int(math.ceil(field_arcsec / pix)))
    while npix % 2:
        npix = fft_size(npix + 1)
    return dataclasses.replace(model, grid=thin.PixelGrid(npix=npix, pixel_arcsec=pix, n_sub=n_sub))


def grid_flux(case, settings=((3.0, 3), (2.2, 3), (6.0, 3), (6.0, 6))):
    """Total flux of the thin model at a case's truth (PA 75 deg) on the uv model grids of pixel
    lambda/(K B_max) x n_sub (the field of fit.ThinDiscModel.for_data, r_out_max = 2 R_out),
    relative to the last (finest) setting."""
    data, truth = oc.load_case(case)
    base = oc.problem(data, truth, "physical", "none")
    p = base.params(jnp.asarray(base.z_init))
    p = {**p, "log_mdot": jnp.asarray(math.log10(truth["mdot_msun_yr"])), "r_out_au": jnp.asarray(truth["r_out_au"]),
         "pa_deg": jnp.asarray(75.0)}
    field = 2.3 * 2.0 * truth["r_out_au"] / truth["dpc"] + 0.4
    rows = []
    for K, ns in settings:
        mdl = _uv_grid_model(base.model, data, field, K, ns)
        rows.append(dict(set=case, K=K, n_sub=ns, npix=mdl.grid.npix, flux_jy=float(np.sum(mdl.sky(p, float(truth["m"]))))))
    for r in rows:
        r["flux_rel_to_finest"] = r["flux_jy"] / rows[-1]["flux_jy"] - 1.0
        print(f"case {case} grid lambda/({r['K']:g} B_max) x n_sub {r['n_sub']}: {r['npix']}^2, flux "
              f"{1e3 * r['flux_jy']:.2f} mJy ({100 * r['flux_rel_to_finest']:+.2f} % against the finest)", flush=True)
    return rows


SCENE = """# case A's scene (tests/data/othercode/case_A/truth.json), the start 0.5 dex and 30 % off the truth
# (experiments/othercode_fit.py); written by experiments/fit_speed.py --cli
[star]
mass_msun = {mass}
radius_rsun = {radius}
teff_k = {teff}

[disc]
mdot_msun_yr = {mdot!r}
r_out_au = {rout!r}
r_in_au = 1.0
t_irr_k = 0.0
preset = "physical"
alpha_visc = 0.01

[spiral]
m = {m}
a_au = 13.5
b = 0.38
amplitude = "alpha"

[dust]
a_max_um = 2000.0

[scene]
freq_ghz = [{freq}]
distance_pc = {dpc}
inclination_deg = 0.0
pa_deg = 30.0

[fit]
free = ["log_mdot", "r_out_au", "pa_deg", "dx_arcsec", "dy_arcsec"]
m = [{m}]
n_starts = 1
solver = "lm"
r_out_max_au = {rmax!r}
star = true
"""


def cli_timing(truth, vis=A8 / "vis.uvfits"):
    """`sgdisc fit --uv` with one start, cold (an empty compilation cache: SGDISC_JAX_CACHE set to a
    fresh directory) and warm (the same cache): the command's wall time, the start's wall time as
    the fit logs it (fit.json), the steps, the model grid and the 1-min load before and after."""
    import subprocess
    import tempfile

    st = truth["star"]
    scene = A8 / "scene.toml"
    scene.write_text(SCENE.format(mass=st["mass_msun"], radius=st["radius_rsun"], teff=st["teff_k"],
                                  mdot=truth["mdot_msun_yr"] / 10**0.5, rout=0.7 * truth["r_out_au"], m=int(truth["m"]),
                                  freq=truth["freq_ghz"], dpc=truth["dpc"], rmax=2.0 * truth["r_out_au"]))
    rows = []
    with tempfile.TemporaryDirectory() as cache:
        for what in ("cold", "warm"):
            out = A8 / f"fit_{what}"
            env = {**os.environ, "SGDISC_JAX_CACHE": cache}
            env.pop("SGDISC_NO_COMPILE_CACHE", None)
            l0 = load()
            t0 = time.perf_counter()
            p = subprocess.run(["sgdisc", "fit", "--uv", str(vis), "--config", str(scene), "--out", str(out)], env=env,
                               capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if p.returncode:
                raise RuntimeError(p.stderr)
            res = json.loads((out / "fit.json").read_text())
            s0 = res["best"]["starts"][0]
            grid = next(ln for ln in p.stdout.splitlines() if "model grid" in ln).split("model grid")[1].strip()
            r = dict(run=what, command_s=wall, start_s=s0["wall_s"], steps=s0["n_steps"], converged=s0["converged"],
                     chi2=s0["chi2"], x=s0["x"], grid=grid, load_before=l0, load_after=load())
            rows.append(r)
            print(f"sgdisc fit --uv A8 ({what}): command {wall:.1f} s, start {r['start_s']:.1f} s, {r['steps']} steps, "
                  f"grid {grid}, chi2 {r['chi2']:.10g} (load {l0} -> {r['load_after']})", flush=True)
    return rows


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sets = list(dict.fromkeys(r["set"] for r in rows))
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    x = np.arange(len(sets))
    for j, kind in enumerate(("direct", "gridded")):
        rr = [next((r for r in rows if r["set"] == s and r["loss"] == kind), None) for s in sets]
        off = (j - 0.5) * 0.38
        for key, a in (("forward_ms", ax[0]), ("start_warm_s", ax[1]), ("ratio", ax[2])):
            a.bar(x + off, [r[key] if r else 0.0 for r in rr], 0.38, label=kind, color=f"C{j}")
    lab = [f"{s}\n{next(r['n_vis'] for r in rows if r['set'] == s)} vis, "
           f"{next(r['npix'] for r in rows if r['set'] == s)}$^2$" for s in sets]
    for a, t in zip(ax, ("forward chi^2 [ms]", "one LM start, warm [s]", "value_and_grad / forward")):
        a.set_xticks(x, lab)
        a.set_title(t, fontsize=10)
        a.legend(fontsize=8)
    ax[0].set_yscale("log")
    ax[2].axhline(3, color="k", lw=0.8, ls="--")
    ax[1].axhline(60, color="k", lw=0.8, ls="--")
    loads = sorted({r["load_start"] for r in rows})
    fig.suptitle(f"sgdisc fit --uv: direct NUFFT vs gridded chi^2 (2 shared cores, 1-min load {loads[0]}-{loads[-1]})",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", nargs="*", default=["A", "A6", "A8"])
    ap.add_argument("--losses", nargs="+", default=None,
                    help="losses to time (default: direct and gridded; A8 gridded only)")
    ap.add_argument("--profile", action="store_true", help="also time the sky, the loss and the Jacobian")
    ap.add_argument("--grid-check", nargs="*", default=[], help="sets whose model-grid sensitivity to measure")
    ap.add_argument("--cli", action="store_true", help="time `sgdisc fit --uv` on A8, cold and warm")
    ap.add_argument("--grid-flux", nargs="*", default=[], help="othercode cases whose model flux per grid to compare")
    a = ap.parse_args(argv)
    data, truth = oc.load_case("A")
    out = ROOT / "experiments" / "fit_speed.json"
    old = json.loads(out.read_text()) if out.exists() else []
    if isinstance(old, list):
        old = {"timings": old}

    def dataset(s):
        if s == "A8":
            if not (A8 / "vis.uvfits").exists():
                raise SystemExit(f"{A8 / 'vis.uvfits'} missing: run experiments/fit_speed_data.py in CASA's environment")
            return fit.read_vis_data(A8 / "vis.uvfits")
        return data if s == "A" else replicated(data, truth, k=int(s[1:]))

    rows = []
    for s in a.sets:
        kinds = a.losses or (("gridded",) if s == "A8" else ("direct", "gridded"))
        rows += measure(s, dataset(s), truth, profile=a.profile, kinds=kinds)
    res = dict(old)
    ran = {(r["set"], r["loss"]) for r in rows}  # rows of the (set, loss) pairs run now replace their old ones
    res["timings"] = [r for r in old.get("timings", []) if (r["set"], r["loss"]) not in ran] + rows
    for s in a.grid_check:
        d = dataset(s)
        ref = next((r for r in res["timings"] if r["set"] == s and r["loss"] == "gridded"), None)
        if ref is None:
            raise SystemExit(f"--grid-check {s}: time the set first (its gridded optimum is the reference point)")
        res.setdefault("grid_check", {})[s] = grid_check(s, d, truth, ref["x"])
    for c in a.grid_flux:
        res.setdefault("grid_flux", {})[c] = grid_flux(c)
    if a.cli:
        res["cli_A8"] = cli_timing(truth)
    out.write_text(json.dumps(res, indent=1))
    if res["timings"]:
        plot(res["timings"], ROOT / "figures" / "fit_speed.png")
    return res


if __name__ == "__main__":
    main()
