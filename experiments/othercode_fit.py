"""sgdisc.fit on data sgdisc did not make (tests/data/othercode: Hyperion temperatures and images,
CASA simobserve visibilities; experiments/othercode_data.py): recovery of log Mdot and R_out per
dataset, preset and temperature treatment, with fit times. Prints a table, writes
figures/othercode_fit.png and experiments/othercode_fit.json.

Temperature treatments: "none" (the thin model's semi-analytic T as it is), "t_scale" (a free
factor on T, the fit's temperature nuisance) and "hyperion_T" (the control: the fit given
Hyperion's own temperatures as a fixed T(R) table, the emission temperature of each column at the
observing frequency; what a Monte Carlo outer loop would converge to if sgdisc's Monte Carlo
agreed with Hyperion's). The preset is reported as a systematic: every
dataset is fitted with both presets.

    python3 experiments/othercode_fit.py [--cases A B] [--presets physical hall2016]
                                         [--nuisance none t_scale hyperion_T] [--m 10] [--starts 2]
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from sgdisc import constants as const  # noqa: E402
from sgdisc import fit  # noqa: E402
from sgdisc.rt import Star  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "othercode"


def load_case(case: str):
    d = DATA / f"case_{case}"
    truth = json.loads((d / "truth.json").read_text())
    return fit.read_vis_data(d / "vis.uvfits"), truth


def emission_temperature_table(case: str, freq_ghz: float, a_max_cm: float = 0.2):
    """(R_cm, T_em): Hyperion's temperatures as the face-on thin-disc emission temperature at the
    observing frequency. Along each column (the cells of one radius, theta from pole to pole, path
    r dtheta) I = sum_j B(T_j) e^(-tau_<j) (1 - e^(-tau_j)) and B(T_em) (1 - e^(-tau)) = I."""
    from sgdisc.blackbody import planck_nu
    from sgdisc.rt.thin import dust_kappa_abs

    t = np.load(DATA / f"case_{case}" / "temperature.npz")
    rw = t["r_walls_au"] * const.AU
    tw = t["theta_walls"]
    r = np.sqrt(rw[1:] * rw[:-1])
    kappa = float(np.asarray(dust_kappa_abs(np.array([freq_ghz]), a_max_cm))[0])
    dtau = kappa * t["rho_dust_r_theta"] * r[:, None] * np.diff(tw)[None, :]
    nu = freq_ghz * 1e9
    B = np.asarray(planck_nu(nu, np.maximum(t["t_r_theta_k"], 1e-3)))
    tau_before = np.cumsum(dtau, axis=1) - dtau
    intensity = np.sum(B * np.exp(-tau_before) * -np.expm1(-dtau), axis=1)
    tau = dtau.sum(axis=1)
    b_em = intensity / np.maximum(-np.expm1(-tau), 1e-300)
    h, k, c = 6.62607015e-27, 1.380649e-16, 2.99792458e10
    t_em = h * nu / k / np.log1p(2 * h * nu**3 / c**2 / np.maximum(b_em, 1e-300))
    ok = (tau > 0) & np.isfinite(t_em)
    return r[ok], t_em[ok]


def problem(data, truth, preset: str, nuisance: str):
    st = truth["star"]
    star = Star(rstar_cm=st["radius_rsun"] * const.R_SUN, teff_k=st["teff_k"], mstar_g=st["mass_msun"] * const.M_SUN)
    r_max = 2.0 * truth["r_out_au"]
    t_table = emission_temperature_table(truth["case"], data.freq_ghz) if nuisance == "hyperion_T" else None
    model = fit.ThinDiscModel.for_data(data, r_out_max_au=r_max, distance_pc=truth["dpc"], mstar_msun=st["mass_msun"],
                                       preset=preset, star=star, t_table=t_table)
    free = ["log_mdot", "r_out_au", "pa_deg", "dx_arcsec", "dy_arcsec"]
    if nuisance == "t_scale":
        free.append("t_scale")
    half = 0.25 * model.grid.npix * model.grid.pixel_arcsec
    specs = {"r_out_au": {"hi": r_max}, "dx_arcsec": {"lo": -half, "hi": half}, "dy_arcsec": {"lo": -half, "hi": half}}
    # the start: an observer's guess, 0.5 dex and 30 % off the truth
    init = {"log_mdot": math.log10(truth["mdot_msun_yr"]) - 0.5, "r_out_au": 0.7 * truth["r_out_au"],
            "incl_deg": 0.0, "pa_deg": 30.0}
    return fit.FitProblem(model, data, free=tuple(free), init=init, specs=specs)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=["A", "B"])
    ap.add_argument("--presets", nargs="+", default=["physical", "hall2016"])
    ap.add_argument("--nuisance", nargs="+", default=["none", "t_scale", "hyperion_T"])
    ap.add_argument("--m", nargs="+", type=int, default=None, help="candidate m (default: the truth's)")
    ap.add_argument("--starts", type=int, default=2)
    a = ap.parse_args(argv)
    rows = []
    for case in a.cases:
        data, truth = load_case(case)
        m_values = tuple(a.m) if a.m else (int(truth["m"]),)
        for preset in a.presets:
            for nz in a.nuisance:
                prob = problem(data, truth, preset, nz)
                t0 = time.perf_counter()
                res = fit.fit(prob, m_values=m_values, n_starts=a.starts, key=jax.random.PRNGKey(0))
                dt = time.perf_counter() - t0
                b = res.best
                lm, elm = b.params["log_mdot"], b.errors.get("log_mdot", float("nan"))
                ro, ero = b.params["r_out_au"], b.errors.get("r_out_au", float("nan"))
                row = dict(case=case, preset=preset, nuisance=nz, m=int(b.m), log_mdot=lm, log_mdot_err=elm,
                           dlog_mdot=lm - math.log10(truth["mdot_msun_yr"]), r_out_au=ro, r_out_err=ero,
                           dr_out_rel=ro / truth["r_out_au"] - 1.0, t_scale=b.params.get("t_scale", 1.0),
                           t_scale_err=b.errors.get("t_scale", float("nan")), chi2_red=b.gof["chi2_reduced"],
                           z=b.gof["z_score"], time_s=dt, n_vis=int(data.u.size))
                rows.append(row)
                print(f"{case} {preset:9s} {nz:8s} m={row['m']:2d}  log Mdot {lm:7.3f} +- {elm:.3f} (d {row['dlog_mdot']:+.3f})"
                      f"  R_out {ro:6.1f} +- {ero:.1f} ({100 * row['dr_out_rel']:+.1f} %)  t_scale {row['t_scale']:.3f}"
                      f"  chi2/dof {row['chi2_red']:.4f}  {dt:.0f} s", flush=True)
    out = ROOT / "experiments" / "othercode_fit.json"
    old = json.loads(out.read_text()) if out.exists() else []
    keys = {(r["case"], r["preset"], r["nuisance"]) for r in rows}
    rows = [r for r in old if (r["case"], r["preset"], r["nuisance"]) not in keys] + rows
    rows.sort(key=lambda r: (r["case"], r["preset"], r["nuisance"]))
    out.write_text(json.dumps(rows, indent=1))
    temps = [temperature_comparison(c) for c in sorted({r["case"] for r in rows})]
    for tc in temps:
        for r0 in (3.0, 10.0, 30.0, 60.0):
            if r0 <= tc["r_au"][-1]:
                i = int(np.argmin(np.abs(tc["r_au"] - r0)))
                print(f"  case {tc['case']} R = {tc['r_au'][i]:5.1f} au: T Hyperion midplane {tc['t_hyperion_mid'][i]:6.1f} K, "
                      f"mass-weighted {tc['t_hyperion_mass'][i]:6.1f} K; fit model {tc['t_model'][i]:6.1f} K "
                      f"(accretion alone {tc['t_model_acc_only'][i]:6.1f} K)")
    plot(rows, ROOT / "figures" / "othercode_fit.png", temps)
    return rows


def temperature_comparison(case: str) -> dict:
    """Hyperion's midplane and mass-weighted T(R) against the fit model's semi-analytic midplane
    T(R) (physical preset, the star) at the true parameters."""
    from sgdisc.disc import solve_disc
    from sgdisc.rt.temperature import semi_analytic_midplane

    d = DATA / f"case_{case}"
    truth = json.loads((d / "truth.json").read_text())
    t = np.load(d / "temperature.npz")
    st = truth["star"]
    star = Star(rstar_cm=st["radius_rsun"] * const.R_SUN, teff_k=st["teff_k"], mstar_g=st["mass_msun"] * const.M_SUN)
    prof = solve_disc(truth["mdot_msun_yr"], truth["r_out_au"], mstar=st["mass_msun"], preset="physical")
    r = t["r_au"][t["r_au"] <= truth["r_out_au"]]
    t_model = np.asarray(semi_analytic_midplane(prof, r * const.AU, 0.0, star))
    t_acc = np.asarray(semi_analytic_midplane(prof, r * const.AU, 0.0, None))
    n = r.size
    return dict(case=case, r_au=r, t_hyperion_mid=t["t_midplane_k"][:n], t_hyperion_mass=t["t_mass_weighted_k"][:n],
                t_model=t_model, t_model_acc_only=t_acc, heating=truth["heating"])


def plot(rows, path, temps=()):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 3.8))
    for tc in temps:
        ln, = ax[2].loglog(tc["r_au"], tc["t_hyperion_mid"], label=f"{tc['case']}: Hyperion midplane ({tc['heating']})")
        ax[2].loglog(tc["r_au"], tc["t_hyperion_mass"], ":", color=ln.get_color(), label=f"{tc['case']}: Hyperion mass-weighted")
        ax[2].loglog(tc["r_au"], tc["t_model"], "--", color=ln.get_color(), label=f"{tc['case']}: fit model (acc + star)")
    ax[2].set_xlabel("R [au]")
    ax[2].set_ylabel("T [K]")
    ax[2].legend(fontsize=6)
    labels = [f"{r['case']} {r['preset'][:4]} {r['nuisance']}" for r in rows]
    y = np.arange(len(rows))
    ax[0].errorbar([r["dlog_mdot"] for r in rows], y, xerr=[r["log_mdot_err"] for r in rows], fmt="o")
    ax[0].axvspan(-0.15, 0.15, color="g", alpha=0.15, label="target ±0.15 dex")
    ax[0].axvline(0, color="k", lw=0.8)
    ax[0].set_yticks(y, labels)
    ax[0].set_xlabel("log Ṁ (fit − truth) [dex]")
    ax[0].legend(fontsize=8)
    ax[1].errorbar([100 * r["dr_out_rel"] for r in rows], y,
                   xerr=[100 * r["r_out_err"] / max(r["r_out_au"], 1e-9) * (1 + r["dr_out_rel"]) for r in rows], fmt="o")
    ax[1].axvspan(-10, 10, color="g", alpha=0.15, label="target ±10 %")
    ax[1].axvline(0, color="k", lw=0.8)
    ax[1].set_yticks(y, [])
    ax[1].set_xlabel("R_out (fit / truth − 1) [%]")
    ax[1].legend(fontsize=8)
    fig.suptitle("sgdisc.fit on Hyperion + CASA simobserve data (tests/data/othercode)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
