"""Scan speed: time per point of the 'disc' quantity set against chunk size, and the wall time of
the 32 x 32 x 3 (Mdot, R_out, T_irr) map of examples/scan_disc.toml on each backend.

    python3 experiments/scan_timing.py [--quick]

Prints a table; saves figures/scan_timing.png (time per point vs chunk size) and
figures/scan_disc_map.png (q over (Mdot, R_out) for each T_irr, read back from the HDF5 file,
with the fragmentation boundary). Compile time is reported apart from run time; every timed call
ends with the results on the host (numpy arrays), i.e. after block_until_ready.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import sgdisc  # noqa: E402
from sgdisc import scan as sc  # noqa: E402

EXAMPLE = os.path.join(ROOT, "examples", "scan_disc.toml")


def per_point_times(chunk_sizes, n_repeat):
    """Seconds per point of compute_chunk (the worker's whole job for one chunk), warm; compile
    time = first call minus a warm call, after clearing JAX's caches."""
    import jax

    rows = []
    for c in chunk_sizes:
        text = open(EXAMPLE).read().replace("chunk_size = 64", f"chunk_size = {c}")
        cfg = sc.load_config(text)
        jax.clear_caches()
        t0 = time.perf_counter()
        sc.compute_chunk(sc._plan_payload(cfg, 0))  # compile for this batch size
        t_first = time.perf_counter() - t0
        ks = np.linspace(1, cfg.n_chunks - 1, n_repeat).astype(int)
        times = []
        for k in ks:
            t0 = time.perf_counter()
            sc.compute_chunk(sc._plan_payload(cfg, int(k)))
            times.append(time.perf_counter() - t0)
        t_run = float(np.median(times))
        rows.append((c, t_first - t_run, t_run, t_run / c))
    return rows


def map_wall_times(tmp, backends):
    out = {}
    for name, kw in backends:
        path = os.path.join(tmp, f"map_{name}.h5")
        t0 = time.perf_counter()
        rep = sc.run_scan(EXAMPLE, path, overwrite=True, progress=False, **kw)
        out[name] = (time.perf_counter() - t0, rep, path)
    return out


def plot_map(path, fig_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = sc.read_scan(path)
    mdot, r_out, t_irr = d.axes["mdot_msun_yr"], d.axes["r_out_au"], d.axes["t_irr_k"]
    q, frag, status = d["q"], d["fragments"], d["disc/status"]
    fig, axes = plt.subplots(1, len(t_irr), figsize=(4.2 * len(t_irr), 3.8), sharey=True, constrained_layout=True)
    qmin, qmax = np.nanmin(q[q > 0]), np.nanmax(q)
    for j, ax in enumerate(np.atleast_1d(axes)):
        qj = np.where(status[:, :, j] >= 0, q[:, :, j], np.nan)
        im = ax.pcolormesh(r_out, mdot, np.log10(np.maximum(qj, 1e-6)), shading="nearest",
                           vmin=np.log10(qmin), vmax=np.log10(qmax), cmap="viridis")
        ax.contour(r_out, mdot, frag[:, :, j].astype(float), levels=[0.5], colors="w", linewidths=1.5)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(r"$R_{\rm out}$ [au]")
        ax.set_title(rf"$T_{{\rm irr}}$ = {t_irr[j]:g} K")
    np.atleast_1d(axes)[0].set_ylabel(r"$\dot M$ [M$_\odot$ yr$^{-1}$]")
    fig.colorbar(im, ax=axes, label=r"$\log_{10} q = \log_{10} M_{\rm disc}/M_*$")
    fig.suptitle("sgdisc scan (examples/scan_disc.toml, physical preset): disc-to-star mass ratio; "
                 "white: fragmentation boundary", fontsize=9)
    fig.savefig(fig_path, dpi=110)
    plt.close(fig)


def plot_timing(rows, fig_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = [r[0] for r in rows]
    fig, ax = plt.subplots(figsize=(4.5, 3.4), constrained_layout=True)
    ax.loglog(c, [1e3 * r[3] for r in rows], "o-", label="run (warm)")
    ax.loglog(c, [r[1] for r in rows], "s--", label="compile [s, total]")
    ax.set_xlabel("chunk size [points]")
    ax.set_ylabel("ms per point  /  s per compile")
    ax.set_title("'disc' quantity set, 256 radii per disc", fontsize=9)
    ax.legend(fontsize=8)
    fig.savefig(fig_path, dpi=110)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer chunk sizes and repeats, serial map only")
    args = ap.parse_args()
    import jax

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f}; jax {jax.__version__} on {jax.devices()[0].platform}")
    backends = [("serial", dict(backend="serial"))]
    if not args.quick:
        backends += [("local x2", dict(backend="local", workers=2)),
                     ("dask x2", dict(backend="dask", workers=2))]
    with tempfile.TemporaryDirectory() as tmp:
        res = map_wall_times(tmp, backends)
        print("\nWall time of the 32 x 32 x 3 (Mdot, R_out, T_irr) disc map (3072 points, chunk 64), "
              "process/cluster start and compilation included (serial: this process, cold):")
        print(f"{'backend':>10} {'wall [s]':>9} {'ms/point':>9}  identical to serial")
        ref = res["serial"][2]
        ref_bytes = open(ref, "rb").read()
        for name, (wall, rep, path) in res.items():
            same = open(path, "rb").read() == ref_bytes
            print(f"{name:>10} {wall:>9.1f} {1e3 * wall / rep.n_points:>9.2f}  {'yes (byte-identical)' if same else 'NO'}")
        counts = res["serial"][1].status_counts["disc"]
        print(f"status counts: {counts}")
        os.makedirs(os.path.join(ROOT, "figures"), exist_ok=True)
        plot_map(ref, os.path.join(ROOT, "figures", "scan_disc_map.png"))
    chunk_sizes = (16, 64) if args.quick else (1, 4, 16, 64, 256)
    rows = per_point_times(chunk_sizes, 3 if args.quick else 7)
    print("\nTime per scan point, 'disc' set (physical preset, 256 radii), warm, median of repeats:")
    print(f"{'chunk':>6} {'compile [s]':>12} {'per chunk [ms]':>15} {'per point [ms]':>15}")
    for c, comp, run, pp in rows:
        print(f"{c:>6} {comp:>12.2f} {1e3 * run:>15.1f} {1e3 * pp:>15.3f}")
    plot_timing(rows, os.path.join(ROOT, "figures", "scan_timing.png"))
    print("\nsaved figures/scan_disc_map.png, figures/scan_timing.png")


if __name__ == "__main__":
    main()
