"""Benchmark of the batched Q = 2 disc solver: radius-solves per second against a scipy brentq
loop in the same process, compile time apart, and solution error against solver settings.

    python3 experiments/bench_disc.py [--quick]

Prints a table and saves figures/disc_solver_speed_accuracy.png.
Reference for the error: scipy.optimize.brentq (xtol 1e-15 in ln T) on the same largest-root
bracket found by a dense (4000-node) numpy scan of the same residual, per radius.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import brentq  # noqa: E402

import sgdisc  # noqa: E402,F401
from sgdisc import constants as c  # noqa: E402
from sgdisc.disc import DiscPhysics, SolverSettings, _ln_mdot_residual, _solve_batch  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
FIG = os.path.join(HERE, "..", "figures", "disc_solver_speed_accuracy.png")


def grid_params(n_mdot, n_r, t_irrs):
    mdot = np.logspace(-9, -5, n_mdot)
    r_out = np.logspace(1, math.log10(400), n_r)
    m, r, t = np.meshgrid(mdot, r_out, np.asarray(t_irrs), indexing="ij")
    b = m.size
    return (jnp.asarray(m.ravel() * c.MSUN_PER_YR), jnp.full(b, c.M_SUN), jnp.asarray(t.ravel()), jnp.full(b, 0.01),
            jnp.full(b, c.AU), jnp.asarray(r.ravel() * c.AU))


def time_solver(args, physics, settings, n_radii, repeats=2):
    t0 = time.perf_counter()
    out = _solve_batch(*args, physics=physics, settings=settings, n_radii=n_radii)
    jax.block_until_ready(out)
    first = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = _solve_batch(*args, physics=physics, settings=settings, n_radii=n_radii)
        jax.block_until_ready(out)
        best = min(best, time.perf_counter() - t0)
    return out, first - best, best


def scipy_reference(physics, ln_omega, ln_mdot, t_irr, alpha_visc, t_min=1.0, t_max=1e6):
    """Per-radius python loop: dense numpy scan for the largest sign change, then brentq."""
    resid_np = jax.jit(jax.vmap(lambda x, th: _ln_mdot_residual(x, th, physics), in_axes=(0, None)))
    resid_1 = jax.jit(lambda x, th: _ln_mdot_residual(x, th, physics))
    out = np.zeros(len(ln_omega))
    t0 = time.perf_counter()
    for i in range(len(ln_omega)):
        th = (ln_omega[i], ln_mdot[i], t_irr[i], alpha_visc[i])
        lo = math.log(max(t_irr[i] * (1 + 1e-9), t_min))
        xs = np.linspace(lo, math.log(t_max), 4000)
        f = np.asarray(resid_np(jnp.asarray(xs), th))
        idx = np.flatnonzero((f[:-1] < 0) & (f[1:] >= 0))
        if len(idx) == 0:
            out[i] = np.nan
            continue
        k = idx[-1]
        out[i] = brentq(lambda x: float(resid_1(x, th)), xs[k], xs[k + 1], xtol=1e-15, rtol=1e-15)
    return out, time.perf_counter() - t0


def numpy_residual(physics):
    """The same residual as sgdisc's kernel, written per scalar in plain python/numpy: what a user
    would write for a scipy loop."""
    from sgdisc.bell_lin_opacity import KAPPA0, RHO_EXP, T_EXP, _ln_cross
    from sgdisc.eos import _GAMMA_TABLE, _LN_T_TABLE

    q, g0, mu = physics.q_toomre, physics.eos.gamma, physics.eos.mu
    ln_k0 = np.log(KAPPA0)
    bounds_cache: dict = {}

    def resid(x, ln_omega, ln_mdot, t_irr, alpha_visc):
        t = math.exp(x)
        gam = g0 if physics.eos.kind == "ideal" else float(np.interp(x, _LN_T_TABLE, _GAMMA_TABLE))
        cs2 = gam * c.K_B * t / (mu * c.M_H)
        om = math.exp(ln_omega)
        sigma = math.sqrt(cs2) * om / (math.pi * c.G * q)
        ln_rho = math.log(om * om / (2 * math.pi * c.G * q * q))
        if ln_omega not in bounds_cache:  # the 7 regime boundaries at this radius, in numpy
            b = [_ln_cross(i, i + 1, ln_rho) for i in range(7)]
            if b[6] < b[5]:
                b[5] = b[6] = _ln_cross(5, 7, ln_rho)
            bounds_cache[ln_omega] = np.maximum.accumulate(np.asarray(b))
        k = int(np.sum(x >= bounds_cache[ln_omega]))
        kap = math.exp(ln_k0[k] + RHO_EXP[k] * ln_rho + T_EXP[k] * x)
        tau = kap * sigma * (0.5 if physics.cooling == "physical" else 1.0)
        if physics.cooling == "physical":
            lam = 8 * c.SIGMA_SB * (t**4 - t_irr**4) / (3 * tau + 1 / tau)
            t_cool = sigma * cs2 / (gam * (gam - 1) * lam)
        else:
            lam = c.SIGMA_SB * (t**4 - t_irr**4) / (tau + 1 / tau)
            t_cool = cs2 / (gam * (gam - 1) * lam)
        alpha = max(4 / (9 * gam * (gam - 1) * t_cool * om) + alpha_visc, physics.alpha_floor)
        return math.log(3 * math.pi * alpha * cs2 * sigma / om) - ln_mdot

    return resid


def scipy_loop_rate(physics, ln_omega, ln_mdot, t_irr, alpha_visc, n=200):
    """Radius-solves/s of a python loop: 64-node bracket scan for the top sign change + brentq."""
    resid = numpy_residual(physics)
    t0 = time.perf_counter()
    for i in range(n):
        a = (float(ln_omega[i]), float(ln_mdot[i]), float(t_irr[i]), float(alpha_visc[i]))
        lo = math.log(max(a[2] * (1 + 1e-9), 1.0))
        xs = np.linspace(lo, math.log(1e6), 64)
        f = np.array([resid(x, *a) for x in xs])
        idx = np.flatnonzero((f[:-1] < 0) & (f[1:] >= 0))
        if len(idx):
            brentq(resid, xs[idx[-1]], xs[idx[-1] + 1], args=a, xtol=1e-12)
    return n / (time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="16x16x4 grid instead of 64x64x4")
    opts = ap.parse_args()
    n = 16 if opts.quick else 64
    n_radii = 256
    t_irrs = (0.0, 10.0, 30.0, 100.0)
    args = grid_params(n, n, t_irrs)
    n_solves = args[0].shape[0] * n_radii
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__}, "
          f"backend {jax.default_backend()}")
    print(f"grid: {n} Mdot x {n} R_out x {len(t_irrs)} T_irr x {n_radii} radii = {n_solves:,} radius-solves")
    print(f"load average at start: {os.getloadavg()[0]:.1f} (other jobs share the cores)\n")

    # reference subset: radii drawn from the grid
    rng = np.random.default_rng(1)
    n_ref = 400
    sub = rng.choice(args[0].shape[0], size=n_ref, replace=False)
    ridx = rng.integers(0, n_radii, size=n_ref)

    rows = []
    # (label, settings): the previous solver ('grid', 32 nodes / 16 Illinois steps = SolverSettings.legacy())
    # and the regime-node solver (default 8 uniform nodes, 2 per turning regime, 14 steps)
    settings_list = [("grid 32/16 (old default)", SolverSettings.legacy()), ("grid 16/8", SolverSettings.legacy(n_grid=16, n_bisect=8)),
                     ("regime 8/2/14 (default)", SolverSettings()), ("regime 8/2/12", SolverSettings(n_bisect=12)),
                     ("regime 16/2/14", SolverSettings(n_grid=16))]
    for phys in (DiscPhysics.physical(), DiscPhysics.hall2016()):
        # reference roots (brentq) on the subset, using the per-radius Omega of the grid
        s = np.linspace(0, 1, n_radii)
        r_in, r_out = np.asarray(args[4])[sub], np.asarray(args[5])[sub]
        r = np.exp(np.log(r_in) + s[ridx] * (np.log(r_out) - np.log(r_in)))
        ln_omega = 0.5 * np.log(c.G * c.M_SUN / r**3)
        ln_mdot = np.log(np.asarray(args[0])[sub])
        t_irr = np.asarray(args[2])[sub]
        av = np.asarray(args[3])[sub]
        ref_x, _ = scipy_reference(phys, ln_omega, ln_mdot, t_irr, av)
        scipy_rate = scipy_loop_rate(phys, ln_omega, ln_mdot, t_irr, av, n=200)
        for label, st in settings_list:
            out, compile_s, run_s = time_solver(args, phys, st, n_radii)
            temp = np.asarray(out["temperature"])[sub, ridx]
            status = np.asarray(out["status"])[sub, ridx]
            ok = np.isfinite(ref_x) & np.isin(status, [0, 1])
            # Sigma ∝ cs ∝ sqrt(gamma T / mu): compare through T (same EoS), rel. error in Sigma
            ref_sigma_ratio = np.exp(0.5 * (np.log(temp[ok]) - ref_x[ok]))
            err = np.max(np.abs(ref_sigma_ratio - 1.0)) if ok.any() else np.nan
            wrong_root = int(np.sum(np.isfinite(ref_x) & ~np.isin(status, [0, 1, 2])))
            rate = n_solves / run_s
            rows.append((phys.name, label, compile_s, run_s, rate, scipy_rate, rate / scipy_rate, err, wrong_root))
            print(f"{phys.name:9s} {label:26s} compile {compile_s:6.2f} s  run {run_s:7.3f} s  "
                  f"{rate:10.3e} solves/s  scipy loop {scipy_rate:9.3e}/s  ratio {rate / scipy_rate:8.1f}  "
                  f"max rel err(Sigma) {err:.2e}  status mismatches {wrong_root}", flush=True)
        old = next(x for x in rows if x[0] == phys.name and x[1].startswith("grid 32/16"))
        new = next(x for x in rows if x[0] == phys.name and x[1].startswith("regime 8/2/14"))
        print(f"{phys.name:9s} new/old in this process: {new[4] / old[4]:.2f}x", flush=True)

    # figure: error vs time per solve
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, marker in (("physical", "o"), ("hall2016", "s")):
        rr = [x for x in rows if x[0] == name]
        t_per = np.array([1e6 / x[4] for x in rr])
        err = np.array([max(x[7], 1e-17) for x in rr])
        ax[0].loglog(t_per, err, marker, label=name)
        for x, tp, e in zip(rr, t_per, err):
            ax[0].annotate(x[1].split(" (")[0], (tp, e), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax[1].semilogy([x[1].split(" (")[0] for x in rr], [x[4] for x in rr], marker + "-", label=name)
    ax[0].axhline(1e-8, color="k", lw=0.8, ls="--")
    ax[0].set_xlabel(f"wall time per radius-solve [µs] (2-core CPU, load {os.getloadavg()[0]:.0f})")
    ax[0].set_ylabel("max relative error in Σ vs brentq")
    ax[0].set_title("accuracy vs cost (method n_grid/[n_regime/]n_iter)")
    ax[0].legend()
    ax[1].axhline(rows[0][5], color="gray", ls=":", label="scipy brentq loop")
    ax[1].axhline(1e6, color="k", lw=0.8, ls="--", label="target 1e6/s")
    ax[1].set_ylabel("radius-solves per second")
    ax[1].tick_params(axis="x", rotation=30)
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(FIG), exist_ok=True)
    fig.savefig(FIG, dpi=120)
    print(f"\nsaved {os.path.relpath(FIG)}")


if __name__ == "__main__":
    main()
