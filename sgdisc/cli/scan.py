"""``sgdisc scan CONFIG.toml --out scan.h5``: a parameter scan written to HDF5 (see docs/scan.md)."""

from __future__ import annotations

from .common import add_max_memory_gb, enable_compilation_cache


def add_parser(sub) -> None:
    p = sub.add_parser(
        "scan", help="scan a grid of discs (Mdot, R_out, T_irr, ...) and write the results to HDF5",
        description="Evaluate the quantity sets of CONFIG.toml over its grid, chunk by chunk, into an HDF5 file. "
                    "A killed scan keeps every finished chunk; --resume computes only the missing points.")
    p.add_argument("config", metavar="CONFIG.toml", help="scan config (see examples/scan_disc.toml)")
    p.add_argument("--out", required=True, help="output HDF5 file")
    p.add_argument("--resume", action="store_true", help="keep the points already in --out and compute the rest")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--backend", choices=("serial", "local", "dask"), default=None,
                   help="serial (default), local (processes; default when --workers is given) or dask (default when "
                        "--dask is given)")
    p.add_argument("--workers", type=int, default=None,
                   help="processes for --backend local (default: CPU count); workers of a local Dask cluster")
    p.add_argument("--dask", metavar="tcp://host:port", default=None, help="address of a running Dask scheduler")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    add_max_memory_gb(p, "the grid's plan")
    p.set_defaults(func=run_scan_cli)


def run_scan_cli(args) -> int:
    from ..scan import run_scan

    # --workers alone means local processes (a worker count with the serial backend would be ignored)
    backend = args.backend or ("dask" if args.dask else "local" if args.workers is not None else "serial")
    if backend == "serial" and args.workers is not None:
        raise ValueError("--workers: not used by --backend serial (use --backend local or dask)")
    if args.dask and backend != "dask":
        raise ValueError(f"--dask: needs --backend dask (got --backend {backend})")
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers: must be a positive integer, got {args.workers}")
    if args.resume and args.overwrite:
        raise ValueError("--resume and --overwrite exclude each other")
    if args.max_memory_gb is not None:
        import os

        from ..plan import default_limits

        default_limits(args.max_memory_gb)  # checked: a positive number
        os.environ["SGDISC_MAX_MEMORY_GB"] = repr(float(args.max_memory_gb))
    enable_compilation_cache()
    rep = run_scan(args.config, args.out, resume=args.resume, overwrite=args.overwrite, backend=backend,
                   workers=args.workers, dask_address=args.dask, progress=not args.quiet)
    counts = "; ".join(f"{s}: " + ", ".join(f"{k} {v}" for k, v in c.items()) for s, c in rep.status_counts.items())
    if not args.quiet:
        print(f"scan: {rep.n_points} points ({rep.n_computed} computed now, {rep.n_missing} missing) in "
              f"{rep.wall_s:.1f} s [{backend}] -> {rep.path}")
        print(f"  status: {counts}")
        for i, name, msg in rep.errors[:5]:
            print(f"  error at point {i} ({name}): {msg}")
        if rep.n_errors > 5:
            print(f"  ... {rep.n_errors - 5} more point errors (status {-2} in the file)")
    if rep.n_missing:
        if not args.quiet:
            print(f"  {rep.n_missing} points could not be computed (worker failures); rerun with --resume")
        return 1
    # every point failed: nothing but failure statuses in every set (an answer such as no-disc is not a failure)
    if rep.status_counts and all(set(c) <= FAILURE_STATUSES for c in rep.status_counts.values()):
        import sys

        print(f"sgdisc scan: error: every point failed ({counts}); see the errors above", file=sys.stderr)
        return 1
    return 0


FAILURE_STATUSES = {"exception", "invalid-input", "not-computed", "stage-error", "non-finite"}
