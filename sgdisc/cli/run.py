"""``sgdisc run [CONFIG.toml] [--out DIR]``: one scene through the whole chain (sgdisc.pipeline)."""

from __future__ import annotations

import argparse
import json

from .common import add_json, add_max_memory_gb


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "run",
        help="run one scene: disc -> structure -> temperatures -> images -> observation -> detectability",
        description=("Run the whole chain for one scene and write model.h5, sky_<freq>GHz.fits (Jy/pixel), "
                     "obs_<freq>GHz.fits (Jy/beam), preview PNGs and summary.json. Without CONFIG: the "
                     "built-in default scene (Hall et al. 2016 Fig. 6.8a disc at 140 pc, 220 and 680 GHz, "
                     "C40-8, 1 h). Keys: examples/default_scene.toml, docs/detect.md. The run is planned "
                     "first (--dry-run prints the plan) and refused over the memory/time limits; it writes "
                     "into a temporary sibling of --out and renames it into place when complete."),
    )
    p.add_argument("config", nargs="?", default=None, help="TOML config (default: the built-in scene)")
    p.add_argument("--out", default=None, help="output directory (overrides [output] dir)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing non-empty output directory (an earlier run's) as a whole")
    p.add_argument("--fidelity", choices=("auto", "max"), default=None, help="overrides the config's fidelity")
    p.add_argument("--seed", type=int, default=None, help="noise seed (overrides the config's seed)")
    p.add_argument("--no-previews", action="store_true", help="skip the PNG previews")
    p.add_argument("--dry-run", action="store_true",
                   help="print the plan (cells, pixels, visibilities, packets, memory, rough time per stage) and stop")
    add_max_memory_gb(p)
    p.add_argument("--max-time-s", type=float, default=None, help="time limit of the plan [s] (default 6 h)")
    add_json(p, "print summary.json (or the plan) to stdout")
    p.set_defaults(func=_run)
    return p


def _run(args) -> int:
    from .. import pipeline, plan

    cfg = pipeline.load_config(args.config)
    if args.fidelity is not None:
        cfg["fidelity"] = args.fidelity
    if args.seed is not None:
        cfg["seed"] = args.seed
    cfg = pipeline.validate_config(cfg)  # the overrides checked like the file's keys (seed range)
    limits = plan.default_limits(args.max_memory_gb, args.max_time_s)
    out = args.out if args.out is not None else cfg["output"]["dir"]
    if args.dry_run:
        res = {"run_id": pipeline.run_id(cfg)}
        p = plan.plan_run(cfg, limits, check=False)
        verdict = "ok"
        try:
            plan.check_plan(p)
        except ValueError as exc:
            verdict = f"refused: {exc}"
        if args.json:
            print(json.dumps({**res, "plan": p.to_json(), "verdict": verdict}, default=pipeline._json_default))
        else:
            print(f"sgdisc run --dry-run: {'default scene' if args.config is None else args.config} -> {out}/ "
                  f"(run id {res['run_id']})")
            print(p.format())
            print(f"  verdict: {verdict}")
        return 0 if verdict == "ok" else 2
    print(f"sgdisc run: {'default scene' if args.config is None else args.config} -> {out}/")
    summary = pipeline.run(cfg, out_dir=out, previews=not args.no_previews, overwrite=args.overwrite, limits=limits)
    print(f"  total        {summary['timings_s']['total']:8.2f} s; summary in {out}/summary.json")
    if args.json:
        print(json.dumps(summary, indent=2, default=pipeline._json_default))
    return 0
