"""Plan before work: what a run will cost, from its config alone (issue 14; ``sgdisc run --dry-run``).

For each stage of ``sgdisc.pipeline.run`` the plan counts what the stage will hold -- radii, uv
samples (visibilities), grid cells, Monte Carlo packets, image pixels (sub-samples included),
CLEAN components -- and turns the counts into bytes and a rough time with per-item costs
measured on the reference runs (constants below, each with its source). It needs no disc solve
and no image: the beam comes from the scene's uv coverage at 12 snapshots along the same track
(within ~5 % of the full track's beam, 0.05 s), the disc's extent is bounded by ``r_out_au``.

A plan that exceeds a limit is refused up front, in one line naming the config key that drives
the largest stage, the estimate and the limit::

    scene.distance_pc: the images need ~117 GiB (npix 110592^2 x 2 frequencies) > the memory limit
    17.6 GiB (75% of this machine's 23.5 GiB; --max-memory-gb to change it)

Limits (``Limits``): memory, by default 75 % of the machine's physical memory (``SGDISC_MAX_MEMORY_GB``
or ``--max-memory-gb`` override), and time, by default 6 h (``SGDISC_MAX_TIME_S`` / ``--max-time-s``).
The estimates are upper bounds on the variable part plus the measured footprint of the imported
stack (``BASE_BYTES``); tests/test_bounds_plan.py compares them with the peak RSS of real runs.
"""

from __future__ import annotations

import dataclasses
import math
import os

__all__ = ["Limits", "StagePlan", "Plan", "default_limits", "plan_run", "check_plan", "plan_disc_cli",
           "plan_fit", "plan_scan_grid", "format_bytes", "machine_memory_bytes"]

GIB = 2.0**30
# Resident set of the imported stack plus XLA compilations: 0.87-1.03 GB peak RSS of the smallest runs
# (tiny, tiny-uv in experiments/plan_memory.py; 0.4 GB after imports and one disc solve)
BASE_BYTES = 0.9e9
DEFAULT_MAX_TIME_S = 6 * 3600.0
SNAPSHOTS = 12  # uv snapshots along the track for the planning beam

# per-item costs (bytes, seconds); seconds are rough (2-core CPU, idle) and only decide refusals
# an order of magnitude away from the limit
B_PER_VIS = 8 * 16  # u, v, w-free: u, v, sigma, weight, elevation, data (complex), model (complex), gridding index
B_PER_CELL = 8 * 6  # rho_gas, coordinates, volumes, the density per dust size counted apart (x n_sizes)
B_PER_CELL_SIZE = 8 * 6  # rho_dust, kappa-weighted density, opacity-weighted copies, temperature per size
# Monte Carlo state per cell and size, per stream: E, T (f8), TR (i4), Eg (n_groups = 8 sub-batch tallies)
B_PER_CELL_SIZE_MC = 8 * 11
B_PER_SUBPIXEL = 8 * 12  # thin images: X, Y, x, y, R, phi, interpolated Sigma/T/tau (measured 98 B: 512-768 px)
B_PER_SUBPIXEL_FREQ = 8 * 4  # thin images: the intensity per frequency and its reductions (measured 36 B)
B_PER_FFT_PIXEL = 8 * 12  # beam mode: padded image, its rFFT, the kernels, noise field, per frequency
B_PER_UV_PIXEL = 8 * 40  # uv mode on the 2 npix image grid: dirty image, PSF (2x), residual, model, FFTs
# blind search: the realisations' images held together (thin-1k of experiments/plan_memory.py: +0.74 GB
# above the other stages for 300 realisations of a 480^2 FFT grid, i.e. ~11 B per realisation-pixel)
B_PER_REALISATION_PIXEL = 8 * 1.5
# uv mode (or auto): per realisation and pixel of the 2 npix image grid; the default scene (auto -> uv,
# 1152^2, 300 realisations): +1.3 GB above the other stages, ~3.2 B
B_PER_REALISATION_PIXEL_UV = 4.0
# The Monte Carlo outer loop of ``sgdisc fit`` (fit.temperature = "monte-carlo"), from the whole
# command on the other codes' data (experiments/othercode_cli.py, session 12, 1e5 packets): peak
# resident memory 5.07 GiB with a 674 000-cell full model (case A), 3.42 and 3.55 GiB with 223 000
# and 221 000 cells (C, D), i.e. ~3.9 kB per cell above ~2.9 GB (the thin fit, its compiled
# programs, the stack). The bound: 3.0 GB + 4.5 kB per cell. Its time per iteration (the full
# model took 52-57 s on A and 26-36 s on C and D): ~2 s + packets x S_PER_PACKET + 6e-5 s per cell.
BYTES_MC_LOOP = 3.0e9
B_PER_CELL_MC_LOOP = 4.5e3
S_PER_CELL_MC_LOOP = 6e-5
S_PER_PACKET = 1.5e-4  # mcrt: 1e6 packets ~ 2.5 min on 2 cores (fidelity.MC_MAX_PACKETS note; 6 s on RADMC's disc)
S_PER_SUBPIXEL_FREQ = 5e-8
S_PER_RAY_FREQ = 2e-6  # 3D ray trace: per ray and frequency (~100-300 cells crossed)
S_PER_VIS = 2e-6  # coverage, weights, degridding
S_PER_UV_PIXEL_COMPONENT = 2e-10  # CLEAN: each component touches the residual box


def machine_memory_bytes() -> float:
    """Physical memory of this machine [bytes] (0 where the OS does not say)."""
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - non-POSIX
        return 0.0


def format_bytes(b: float) -> str:
    if b >= GIB:
        return f"{b / GIB:.3g} GiB"
    if b >= 2.0**20:
        return f"{b / 2.0**20:.3g} MiB"
    return f"{b / 1024:.3g} KiB"


@dataclasses.dataclass(frozen=True)
class Limits:
    """Refuse a plan above ``max_bytes`` of memory or ``max_time_s`` of (rough) time; ``source``
    says where the numbers came from (for the refusal's one line)."""

    max_bytes: float
    max_time_s: float
    source: str = ""


MEMORY_FRACTION = 0.75  # of physical memory: the rest for the OS and the processes beside the run


def default_limits(max_memory_gb=None, max_time_s=None) -> Limits:
    """MEMORY_FRACTION of physical memory and 6 h, unless given (or SGDISC_MAX_MEMORY_GB / SGDISC_MAX_TIME_S)."""
    src = []
    if max_memory_gb is None and os.environ.get("SGDISC_MAX_MEMORY_GB"):
        max_memory_gb, src = os.environ["SGDISC_MAX_MEMORY_GB"], ["SGDISC_MAX_MEMORY_GB"]
    if max_memory_gb is None:
        phys = machine_memory_bytes()
        mem = MEMORY_FRACTION * phys if phys > 0 else 8 * GIB
        src.append(f"{MEMORY_FRACTION:.0%} of this machine's {format_bytes(phys)}; --max-memory-gb to change it" if phys > 0
                   else "8 GiB (memory size unknown); --max-memory-gb to change it")
    else:
        mem = _positive("max_memory_gb", max_memory_gb) * GIB
        src = src or ["--max-memory-gb"]
    if max_time_s is None and os.environ.get("SGDISC_MAX_TIME_S"):
        max_time_s = os.environ["SGDISC_MAX_TIME_S"]
    t = DEFAULT_MAX_TIME_S if max_time_s is None else _positive("max_time_s", max_time_s)
    return Limits(max_bytes=mem, max_time_s=t, source="; ".join(src))


def _positive(name, v) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a positive number, got {v!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise ValueError(f"{name}: must be a positive number, got {v!r}")
    return x


@dataclasses.dataclass(frozen=True)
class StagePlan:
    """One stage: counts (what it holds), bytes (its peak on top of BASE_BYTES), time_s (rough),
    key (the config key that drives it, named in a refusal), what (the counts in words)."""

    name: str
    counts: dict
    bytes: float
    time_s: float
    key: str
    what: str


@dataclasses.dataclass(frozen=True)
class Plan:
    stages: tuple
    limits: Limits
    notes: tuple = ()

    @property
    def peak_bytes(self) -> float:
        """Stages run one after another; the structure (3D model) stays alive through the images."""
        by = {s.name: s.bytes for s in self.stages}
        keep = by.get("structure", 0.0)
        return BASE_BYTES + max(s.bytes + (keep if s.name in ("temperature", "images", "observe", "detect") else 0.0)
                                for s in self.stages)

    @property
    def time_s(self) -> float:
        return float(sum(s.time_s for s in self.stages))

    def to_json(self) -> dict:
        return {"stages": {s.name: {"counts": s.counts, "bytes": s.bytes, "time_s": s.time_s, "key": s.key,
                                    "what": s.what} for s in self.stages},
                "peak_bytes": self.peak_bytes, "time_s": self.time_s,
                "limits": {"max_bytes": self.limits.max_bytes, "max_time_s": self.limits.max_time_s,
                           "source": self.limits.source},
                "notes": list(self.notes), "estimate": "upper bounds from the config (sgdisc.plan)"}

    def format(self) -> str:
        lines = [f"  {'stage':<12s} {'memory':>10s} {'time':>10s}  what"]
        for s in self.stages:
            lines.append(f"  {s.name:<12s} {format_bytes(s.bytes):>10s} {_fmt_time(s.time_s):>10s}  {s.what}")
        lines.append(f"  {'peak':<12s} {format_bytes(self.peak_bytes):>10s} {_fmt_time(self.time_s):>10s}  "
                     f"(limits {format_bytes(self.limits.max_bytes)}, {_fmt_time(self.limits.max_time_s)})")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


def _fmt_time(t: float) -> str:
    if t < 120:
        return f"{t:.3g} s"
    if t < 7200:
        return f"{t / 60:.3g} min"
    if t < 86400 * 3:
        return f"{t / 3600:.3g} h"
    return f"{t / 86400:.3g} d"


def check_plan(plan: Plan) -> Plan:
    """ValueError (one line naming the driving key, the estimate and the limit) if over a limit."""
    lim = plan.limits
    if plan.peak_bytes > lim.max_bytes:
        s = max(plan.stages, key=lambda x: x.bytes)
        raise ValueError(f"{s.key}: the {s.name} stage needs ~{format_bytes(plan.peak_bytes)} ({s.what}) > the "
                         f"memory limit {format_bytes(lim.max_bytes)} ({lim.source or 'limit'})")
    if plan.time_s > lim.max_time_s:
        s = max(plan.stages, key=lambda x: x.time_s)
        raise ValueError(f"{s.key}: the {s.name} stage would take ~{_fmt_time(s.time_s)} ({s.what}) > the time "
                         f"limit {_fmt_time(lim.max_time_s)} (--max-time-s to change it)")
    return plan


# ----------------------------------------------------------------------------------- run
def _planning_beam(cfg, f):
    """(Beam, qmax [wavelengths], n_vis) of the scene at frequency f: the real coverage and weights
    at SNAPSHOTS integrations along the same track (the full track's count for n_vis)."""
    import numpy as np

    from .config import scene_for
    from .observe import coverage
    from .observe.simulate import _weights, predict_beam

    sc = scene_for(cfg, f)
    n_int = max(1, int(math.ceil(sc.time_s / sc.integration_s)))
    from .observe.arrays import load_config

    n_bl = load_config(sc.array).n_baselines
    coarse = sc.replace(integration_s=sc.time_s / SNAPSHOTS) if n_int > SNAPSHOTS else sc
    cov = coverage(coarse)
    beam = predict_beam(cov, _weights(cov, coarse, 256, 0.01))
    qmax = float(np.max(np.hypot(cov.u, cov.v)))
    return beam, qmax, n_bl * n_int * int(sc.n_channels)


def _n_theta(h_over_r=0.1, h_min=0.03, n_h=5.0, cells_per_h=4.0, growth=1.15):
    psi_max = min(n_h * h_over_r, math.pi / 2 - 0.05)
    dpsi0 = h_min / cells_per_h
    return max(1, int(math.ceil(math.log1p(psi_max * (growth - 1) / dpsi0) / math.log(growth))))


def plan_run(cfg: dict, limits: Limits | None = None, *, check: bool = True, write: bool = True) -> Plan:
    """The plan of ``pipeline.run(cfg)`` (cfg as validate_config returns it); refused (ValueError)
    over ``limits`` (default_limits()) unless check=False.

    It solves the 1D disc (256 radii: the disc's edge and thickness decide the fidelity choices;
    a disc without a solution is refused here, as run refuses it) and makes
    ``fidelity.choose_fidelity``'s choices with the planning beams, then counts with
    ``grid.choose_grid``'s rules; nothing 2D or 3D is allocated."""
    import numpy as np

    from . import constants as const
    from .disc import solution_report, solve_disc
    from .fidelity import MC_MAX_PACKETS, choose_fidelity
    from .grid import choose_grid

    limits = limits or default_limits()
    d, s, dust, sp = cfg["disc"], cfg["scene"], cfg["dust"], cfg["spiral"]
    freqs = [float(f) for f in s["freq_ghz"]]
    nf = len(freqs)
    notes = []
    # 1. disc
    prof = solve_disc(d["mdot_msun_yr"], d["r_out_au"], mstar=cfg["star"]["mass_msun"], t_irr=d["t_irr_k"],
                      r_in=d["r_in_au"], alpha_visc=d["alpha_visc"], preset=d["preset"])
    sol = solution_report(prof)
    if not sol.ok:
        raise ValueError(f"disc.mdot_msun_yr: {sol.message}")
    sig = np.asarray(prof.sigma)
    if not np.any(sig > 0):
        raise ValueError("disc: the solver found no disc (Sigma = 0 everywhere) for these parameters")
    r_edge = float(np.asarray(prof.r)[np.nonzero(sig > 0)[0][-1]]) / const.AU
    stages = [StagePlan("disc", {"radii": 256}, 256 * 39 * 8 * 40, 2.0, "disc.mdot_msun_yr", "256 radii")]
    # 2. scene: uv coverage per frequency
    beams, qmax, n_vis = {}, {}, {}
    for f in freqs:
        beams[f], qmax[f], n_vis[f] = _planning_beam(cfg, f)
    nv = max(n_vis.values())
    stages.append(StagePlan("scene", {"visibilities_per_frequency": nv}, nv * B_PER_VIS, nf * (0.5 + nv * S_PER_VIS),
                            "scene.time_s", f"{nv:.3g} visibilities x {nf} frequencies"))
    fid = choose_fidelity(cfg, beams, qmax, r_edge, profile=prof)
    t_model = fid["temperature"]["value"]
    mc = t_model != "semi-analytic"
    thin = fid["imaging"]["value"] == "thin"
    n_sizes = int(fid["n_sizes"]["value"])
    # 3. structure: choose_grid's cells (run coarsens the beam grid to its max_cells)
    m = sp["m"] if sp["m"] != "auto" else 10
    max_cells = 5.0e6
    g = choose_grid(prof, m=float(m), b=float(sp["b"]), beam_au=float(fid["grid_beam_au"]["value"]),
                    max_cells=float("inf"))
    cells = float(np.prod(g.shape))
    if cells > max_cells:
        notes.append(f"the beam grid ({cells:.3g} cells) is coarsened to choose_grid's {max_cells:.0e}-cell limit")
        cells = max_cells
    c = cells if (write or not thin) else 0.0
    stages.append(StagePlan("structure", {"cells": int(c), "dust_sizes": n_sizes},
                            c * (B_PER_CELL + B_PER_CELL_SIZE * n_sizes), 1.0 + c * n_sizes * 2e-6, "dust.n_sizes",
                            f"{c:.3g} cells x {n_sizes} dust sizes" if c else "no 3D grid (thin-disc images)"))
    # 4. temperatures: Monte Carlo packets (auto may rescale them up to MC_MAX_PACKETS)
    n_ph = int(fid["n_photons"]["value"]) if mc else 0
    rescale = mc and cfg["fidelity"] == "auto" and n_ph < MC_MAX_PACKETS
    n_run = n_ph + (MC_MAX_PACKETS if rescale else 0)  # the first try plus, at worst, the rescaled rerun
    streams = 2 if (os.cpu_count() or 1) >= 2 else 1  # fidelity.mc_config on a CPU
    b_mc = c * n_sizes * B_PER_CELL_SIZE_MC * streams if mc else c * n_sizes * 8 * 2
    stages.append(StagePlan("temperature", {"packets": n_run, "model": t_model}, b_mc,
                            0.5 + n_run * S_PER_PACKET + c * 1e-6, "rt.n_photons",
                            t_model + (f", {n_run:.3g} packets on {c:.3g} cells x {n_sizes} sizes" if mc else "")))
    stages += _plan_images_and_observe(cfg, fid, beams, nv, r_edge, mc)
    plan = Plan(tuple(stages), limits, tuple(notes))
    return check_plan(plan) if check else plan


def _plan_images_and_observe(cfg, fid, beams, nv, r_edge, mc) -> list:
    """The images, observe and (blind search) detect stages of ``plan_run``; nv: visibilities per frequency."""
    from .fidelity import THIN_N_SUB, fft_even

    s = cfg["scene"]
    nf = len(s["freq_ghz"])
    thin = fid["imaging"]["value"] == "thin"
    stages = []
    # 5. images: one camera for all frequencies
    pix = float(fid["image"]["value"]["pixel_arcsec"])
    npix = int(fid["image"]["value"]["npix"])
    incl = float(s["inclination_deg"]) > 0
    if thin:
        sub = (npix * THIN_N_SUB) ** 2
        b_img = sub * (B_PER_SUBPIXEL + B_PER_SUBPIXEL_FREQ * nf)
        t_img = 1.0 + sub * nf * S_PER_SUBPIXEL_FREQ
        what = f"npix {npix}^2 x {THIN_N_SUB}^2 sub-samples x {nf} frequencies (thin disc)"
    else:
        rays = npix * npix * 4.0
        b_img = rays * 8 * (6 + 2 * nf) * (2 if incl else 1) + (4 * rays * nf * 8 if mc else 0)
        t_img = 1.0 + rays * nf * S_PER_RAY_FREQ * (2 if incl else 1) * (5 if mc else 1)
        what = f"npix {npix}^2, ~{rays:.3g} rays x {nf} frequencies (3D ray trace)"
    key = "disc.r_out_au" if r_edge / 100.0 > 140.0 / float(s["distance_pc"]) else "scene.distance_pc"
    stages.append(StagePlan("images", {"npix": npix, "pixel_arcsec": pix}, b_img, t_img, key, what))
    # 6./7. observations and detection, one frequency at a time
    mode = fid["mode"]["value"]
    bmaj = max(b.bmaj for b in beams.values())
    big = fft_even(npix + 2 * 8 * bmaj / 2.3548 / pix)
    b_beam = big * big * B_PER_FFT_PIXEL * 2  # noisy and noiseless observations
    n_comp = int(s.get("clean_niter", 2000))
    if mode == "beam":
        b_obs, t_obs, what = b_beam, nf * (1.0 + big * big * 2e-7), f"beam mode, FFT {big}^2"
        counts = {"fft_pixels": big * big}
    else:  # uv (and auto, which may choose it)
        N = 2 * npix
        b_obs = N * N * B_PER_UV_PIXEL + nv * B_PER_VIS + b_beam
        t_obs = nf * (2.0 + nv * S_PER_VIS * 4 + min(n_comp, 10000) * N * N * S_PER_UV_PIXEL_COMPONENT)
        what = (f"{'uv' if mode == 'uv' else 'auto (uv at worst)'} mode: image {N}^2, {nv:.3g} visibilities, "
                f"<= {n_comp} CLEAN components")
        counts = {"image_pixels": N * N, "visibilities": nv, "clean_components": n_comp}
    stages.append(StagePlan("observe", counts, b_obs, t_obs,
                            "scene.time_s" if nv * B_PER_VIS > 0.5 * b_obs else key, what))
    # the blind search ([detect], sgdisc.blind): n_null + n_real noise realisations of the observation
    det = cfg.get("detect", {})
    if det.get("blind"):
        n_rl = int(det.get("n_null", 0)) + int(det.get("n_real", 0))
        px = big * big if mode == "beam" else (2 * npix) ** 2
        b_rl = B_PER_REALISATION_PIXEL if mode == "beam" else B_PER_REALISATION_PIXEL_UV
        stages.append(StagePlan("detect", {"realisations": n_rl, "pixels": px}, n_rl * px * b_rl,
                                nf * (1.0 + n_rl * px * 5e-8), key if px > 4096**2 else "detect.n_null",
                                f"blind search: {n_rl} realisations x {px:.3g} pixels"))
    return stages


# ------------------------------------------------------------------------- other commands
def plan_disc_cli(n_discs: int, n_radii: int, limits: Limits | None = None) -> Plan:
    """``sgdisc disc`` / ``max-mdot``: the solver holds ~40 fields x 39 bracketing nodes per radius
    and disc (solved in chunks of 4096 radii x discs, but the profile keeps ~30 fields per radius)."""
    limits = limits or default_limits()
    n = float(n_discs) * float(n_radii)
    st = StagePlan("disc", {"discs": int(n_discs), "radii": int(n_radii)}, n * 8 * 40 + 4096 * 39 * 8 * 40,
                   1.0 + n * 2e-6, "--n-radii", f"{n_discs} disc(s) x {n_radii} radii")
    return check_plan(Plan((st,), limits))


def plan_fit(npix: int, n_sub: int = 3, n_free: int = 6, n_data: int = 0, limits: Limits | None = None, *,
             mc_cells: int = 0, mc_packets: int = 0, mc_outer: int = 0) -> Plan:
    """``sgdisc fit``: the thin-disc model on (npix n_sub)^2 sub-pixels, differentiated forward in
    each free parameter (Levenberg-Marquardt's Jacobian): ~30 float64 intermediates per sub-pixel
    and tangent, plus the Jacobian (n_data x n_free). A 1024^2 image, n_sub 3, 6 free parameters:
    ~16 GiB (the issue-14 run grew to 17 GB before it was killed).

    With ``mc_outer`` > 0, the Monte Carlo outer loop too (``sgdisc.fit_mc``): each of at most
    mc_outer iterations builds the full model on ``mc_cells`` cells (``fit_mc.loop_grid_cells``)
    and runs ``mc_packets`` packets; memory BYTES_MC_LOOP + B_PER_CELL_MC_LOOP per cell beside the
    thin fit, time ~2 s + packets S_PER_PACKET + cells S_PER_CELL_MC_LOOP per iteration (the
    measured runs above). A refusal names fit.temperature where the loop's memory is over the
    limit, fit.mc_packets or fit.mc_outer where its time is."""
    limits = limits or default_limits()
    sub = (float(npix) * n_sub) ** 2
    b = sub * 8 * 30 * (n_free + 1) + float(n_data) * (n_free + 2) * 8
    st = StagePlan("fit", {"npix": int(npix), "n_sub": int(n_sub), "free": int(n_free), "data": int(n_data)}, b,
                   1.0 + sub * (n_free + 1) * 2e-7 * 200, "fit.n_sub",
                   f"model {npix}^2 x {n_sub}^2 sub-pixels x {n_free} free parameters")
    stages = [st]
    if mc_outer:
        cells, n_ph, n_it = float(mc_cells), float(mc_packets), int(mc_outer)
        b_loop = BYTES_MC_LOOP - BASE_BYTES + cells * B_PER_CELL_MC_LOOP + b
        t_packets, t_cells = n_ph * S_PER_PACKET, cells * S_PER_CELL_MC_LOOP
        t_loop = n_it * (2.0 + t_packets + t_cells + st.time_s / 10)  # a refit: ~1/10 of a fit's steps
        # the loop's stage holds the thin fit's too: name the thin fit's key where that alone is over
        key = ("fit.n_sub" if BASE_BYTES + b > limits.max_bytes else
               "fit.temperature" if BASE_BYTES + b_loop > limits.max_bytes else
               "fit.mc_packets" if t_packets >= t_cells else "fit.mc_outer")
        stages.append(StagePlan("mc_loop", {"cells": int(cells), "packets": int(n_ph), "iterations": n_it}, b_loop,
                                t_loop, key, f"Monte Carlo outer loop: <= {n_it} x {n_ph:.3g} packets on a "
                                             f"{cells:.3g}-cell full model"))
    return check_plan(Plan(tuple(stages), limits))


def plan_scan_grid(n_points: int, n_axes: int, n_quantities: int, chunk_size: int,
                   limits: Limits | None = None) -> Plan:
    """``sgdisc scan``: the driver holds the flat grid (n_points x n_axes) and one chunk's results;
    the HDF5 datasets are written chunk by chunk (n_points x n_quantities x 8 B on disk)."""
    limits = limits or default_limits()
    n = float(n_points)
    st = StagePlan("scan", {"points": int(n_points), "axes": n_axes, "quantities": n_quantities},
                   n * 8 * (n_axes + 3) + chunk_size * 8 * (n_quantities + n_axes) * 40, 0.0, "axes",
                   f"{n:.3g} points x {n_axes} axes")
    return check_plan(Plan((st,), limits))
