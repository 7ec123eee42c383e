"""``sgdisc disc`` and ``sgdisc max-mdot``: the steady disc from the command line.

Units on the command line: Mdot in Msun/yr, radii in au, masses in Msun, temperatures in K.
"""

from __future__ import annotations

import json
import math

from .common import add_json, compilation_cache_dir, enable_compilation_cache, finite  # noqa: F401


MAX_N_RADII = 100_000


def _common(p):
    p.add_argument("--r-out", type=float, required=True, help="outer radius [au]")
    p.add_argument("--mstar", type=float, default=1.0, help="stellar mass [Msun] (default 1)")
    p.add_argument("--t-irr", type=float, default=0.0, help="irradiation temperature [K] (default 0)")
    p.add_argument("--r-in", type=float, default=None, help="inner radius [au] (default 1)")
    p.add_argument("--alpha-visc", type=float, default=0.01, help="non-gravitational alpha (default 0.01)")
    p.add_argument("--preset", default="physical", help="physical (default) or hall2016")
    p.add_argument("--n-radii", type=int, default=256, help="radii, log-spaced r_in..r_out (default 256)")
    p.add_argument("--allow-partial", action="store_true",
                   help="print a disc that has no solution at some radii (exit 0) instead of refusing it (exit 2)")
    add_json(p)


def add_parser(sub) -> None:
    p = sub.add_parser("disc", help="solve one steady self-gravitating disc and summarise it")
    p.add_argument("--mdot", type=float, required=True, help="accretion rate [Msun/yr]")
    _common(p)
    p.set_defaults(func=run_disc)

    p = sub.add_parser("max-mdot", help="largest Mdot a disc of given R_out sustains without fragmenting")
    _common(p)
    p.set_defaults(func=run_max_mdot)


def _kwargs(args):
    from ..disc import DEFAULT_R_IN_AU

    for name in ("r_out", "mstar", "t_irr", "alpha_visc"):
        finite(name, getattr(args, name))
    r_in = DEFAULT_R_IN_AU if args.r_in is None else finite("r_in", args.r_in)
    if not 2 <= args.n_radii <= MAX_N_RADII:
        raise ValueError(f"--n-radii: must lie in [2, {MAX_N_RADII}] (Delta ln r = 1e-4 over 1-1e4 au at the top), "
                         f"got {args.n_radii}")
    from ..plan import plan_disc_cli

    plan_disc_cli(1, args.n_radii)  # refused in one line over the memory limit
    return dict(mstar=args.mstar, t_irr=args.t_irr, r_in=r_in, alpha_visc=args.alpha_visc,
                preset=args.preset, n_radii=args.n_radii), r_in


def run_disc(args) -> int:
    enable_compilation_cache()
    import numpy as np

    from .. import constants as const
    from ..disc import STATUS_NAMES, disc_mass, fragmentation_radius, fragments, solution_report, solve_disc

    finite("mdot", args.mdot)
    kw, r_in = _kwargs(args)
    prof = solve_disc(args.mdot, args.r_out, **kw)
    sol = solution_report(prof)
    if sol.status == "none" or (sol.status == "partial" and not args.allow_partial):
        raise ValueError(f"--mdot: {sol.message}" + ("; --allow-partial prints it anyway" if sol.status == "partial"
                                                     else ""))
    m = float(disc_mass(prof)) / const.M_SUN
    frag = bool(fragments(prof))
    r_frag = float(fragmentation_radius(prof)) / const.AU if frag else None
    status = np.asarray(prof.status)
    counts = {STATUS_NAMES[k]: int(np.sum(status == k)) for k in STATUS_NAMES}
    out = {
        "mdot_msun_yr": args.mdot,
        "r_out_au": args.r_out,
        "r_in_au": r_in,
        "mstar_msun": args.mstar,
        "t_irr_k": args.t_irr,
        "preset": args.preset,
        "disc_mass_msun": m,
        "q": m / args.mstar,
        "fragments": frag,
        "r_frag_au": r_frag,
        "alpha_max": float(np.max(np.asarray(prof.alpha))),
        "alpha_grav_max": float(np.max(np.asarray(prof.alpha_grav))),
        "n_radii": args.n_radii,
        "status_counts": counts,
        "solution": sol.status,
        "no_root_ranges_au": [list(r) for r in sol.no_root_ranges_au],
    }
    if args.json:
        print(json.dumps(out))
        return 0
    r_au = np.asarray(prof.r) / const.AU
    print(f"Steady Q=2 disc ({args.preset} preset): Mdot = {args.mdot:.3g} Msun/yr, "
          f"R = {r_in:g}-{args.r_out:g} au, M* = {args.mstar:g} Msun, T_irr = {args.t_irr:g} K")
    print(f"  disc mass      {m:.4g} Msun   (q = M_disc/M* = {m / args.mstar:.4g})")
    print(f"  fragments      {'yes, at r = %.3g au' % r_frag if frag else 'no'}")
    print(f"  alpha_max      {out['alpha_max']:.3g}   (alpha_grav max {out['alpha_grav_max']:.3g}; "
          f"spiral amplitude alpha_grav^1/2 up to {math.sqrt(max(out['alpha_grav_max'], 0.0)):.3g})")
    print("  radii by status: " + ", ".join(f"{k} {v}" for k, v in counts.items() if v))
    if not sol.ok:
        print(f"  WARNING: {sol.message}")
    print(f"  {'r [au]':>9} {'Sigma [g/cm2]':>14} {'T [K]':>9} {'tau':>10} {'beta':>10} {'alpha':>9}  status")
    for i in np.unique(np.linspace(0, len(r_au) - 1, 9).astype(int)):
        print(f"  {r_au[i]:9.3g} {float(prof.sigma[i]):14.4g} {float(prof.temperature[i]):9.4g} "
              f"{float(prof.tau[i]):10.3g} {float(prof.beta[i]):10.3g} {float(prof.alpha[i]):9.3g}  {STATUS_NAMES[int(status[i])]}")
    return 0


def run_max_mdot(args) -> int:
    enable_compilation_cache()
    from ..disc import max_mdot

    kw, r_in = _kwargs(args)
    value, status = max_mdot(args.r_out, **kw)
    value, status = float(value), int(status)
    note = {0: "ok", 1: "fragments at every Mdot in range", 2: "no fragmentation in range"}[status]
    if status != 0:  # no Mdot_max: one line, exit 2 (the --json object says the same)
        lo, hi = 1e-12, 1e-2
        raise ValueError(f"--r-out: no Mdot_max for R_out = {args.r_out:g} au, M* = {args.mstar:g} Msun, "
                         f"T_irr = {args.t_irr:g} K ({args.preset}): the disc "
                         + (f"fragments already at Mdot = {lo:g} Msun/yr" if status == 1 else
                            f"does not fragment up to Mdot = {hi:g} Msun/yr") + " (the search range)")
    if args.json:
        print(json.dumps({"mdot_max_msun_yr": value if math.isfinite(value) else None, "status": note,
                          "r_out_au": args.r_out, "r_in_au": r_in, "mstar_msun": args.mstar,
                          "t_irr_k": args.t_irr, "preset": args.preset, "n_radii": args.n_radii}))
    else:
        print(f"Mdot_max({args.r_out:g} au, M* = {args.mstar:g} Msun, T_irr = {args.t_irr:g} K, {args.preset}) = "
              f"{value:.4g} Msun/yr ({note})")
    return 0
