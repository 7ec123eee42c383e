"""Copy ALMA 12-m antenna configurations from the casadata package into sgdisc/data/alma/.

Run once in the casatools virtual environment (casadata is never a dependency of sgdisc)::

    python experiments/extract_alma_configs.py

Copies alma.cycle4.{1..9}.cfg (Cycle-4 C40-1..C40-9) and alma.cycle{10,11,12}.{1..10}.cfg
verbatim (``coordsys=LOC``: local tangent plane, x east, y north, z up, metres) and writes
PROVENANCE with the casadata version and the SHA-256 of each file.
CASA writes a casa-*.log file into the working directory: run it from a scratch directory.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys

import casadata

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "sgdisc", "data", "alma")
NAMES = [f"alma.cycle4.{i}.cfg" for i in range(1, 10)] + [
    f"alma.cycle{c}.{i}.cfg" for c in (10, 11, 12) for i in range(1, 11)
]


def main() -> int:
    src = os.path.join(casadata.datapath, "alma", "simmos")
    os.makedirs(OUT, exist_ok=True)
    try:
        from importlib.metadata import version
        ver = version("casadata")
    except Exception:  # pragma: no cover
        ver = "unknown"
    lines = [
        "ALMA 12-m array antenna configurations, copied verbatim from the casadata package",
        f"(version {ver}, LGPL), directory casadata/__data__/alma/simmos/, by",
        "experiments/extract_alma_configs.py. Format: '# observatory=ALMA', '# coordsys=LOC',",
        "then rows 'x y z diam pad' in metres in the local tangent plane (x east, y north, z up).",
        "alma.cycle4.N.cfg = Cycle-4 configuration C40-N (40 antennas); alma.cycle1X.N.cfg are the",
        "Cycle 10/11/12 C43-N (or C-N) configurations (43 antennas).",
        "",
        "sha256  file",
    ]
    for name in NAMES:
        shutil.copyfile(os.path.join(src, name), os.path.join(OUT, name))
        with open(os.path.join(OUT, name), "rb") as fh:
            lines.append(f"{hashlib.sha256(fh.read()).hexdigest()}  {name}")
    with open(os.path.join(OUT, "PROVENANCE"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print(f"copied {len(NAMES)} configurations to {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
