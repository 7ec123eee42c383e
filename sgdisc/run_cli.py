"""``sgdisc run [CONFIG.toml] [--out DIR]``: one scene through the whole chain (sgdisc.pipeline)."""

from __future__ import annotations

import argparse
import json


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "run",
        help="run one scene: disc -> structure -> temperatures -> images -> observation -> detectability",
        description=("Run the whole chain for one scene and write model.h5, sky_<freq>GHz.fits (Jy/pixel), "
                     "obs_<freq>GHz.fits (Jy/beam), preview PNGs and summary.json. Without CONFIG: the "
                     "built-in default scene (Hall et al. 2016 Fig. 6.8a disc at 140 pc, 220 and 680 GHz, "
                     "C40-8, 1 h). Keys: examples/default_scene.toml, docs/detect.md."),
    )
    p.add_argument("config", nargs="?", default=None, help="TOML config (default: the built-in scene)")
    p.add_argument("--out", default=None, help="output directory (overrides [output] dir)")
    p.add_argument("--fidelity", choices=("auto", "max"), default=None, help="overrides the config's fidelity")
    p.add_argument("--seed", type=int, default=None, help="noise seed (overrides the config's seed)")
    p.add_argument("--no-previews", action="store_true", help="skip the PNG previews")
    p.add_argument("--json", action="store_true", help="print summary.json to stdout")
    p.set_defaults(func=_run)
    return p


def _run(args) -> int:
    from . import pipeline

    cfg = pipeline.load_config(args.config)
    if args.fidelity is not None:
        cfg["fidelity"] = args.fidelity
    if args.seed is not None:
        if args.seed < 0:
            raise ValueError(f"seed: must be >= 0, got {args.seed}")
        cfg["seed"] = args.seed
    out = args.out if args.out is not None else cfg["output"]["dir"]
    print(f"sgdisc run: {'default scene' if args.config is None else args.config} -> {out}/")
    summary = pipeline.run(cfg, out_dir=out, previews=not args.no_previews)
    print(f"  total        {summary['timings_s']['total']:8.2f} s; summary in {out}/summary.json")
    if args.json:
        print(json.dumps(summary, indent=2, default=pipeline._json_default))
    return 0
