"""Run the slow checks (``pytest -m slow``, excluded from the default run) and print a table of
their durations and outcomes.

    python3 experiments/run_slow_tests.py            # every slow test
    python3 experiments/run_slow_tests.py -k fidelity  # extra arguments go to pytest

The table is read from pytest's JUnit XML report (per test: setup + call + teardown seconds).
Exit status: pytest's.
"""

import os
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main(argv):
    with tempfile.TemporaryDirectory(prefix="sgdisc-slow-") as tmp:
        report = os.path.join(tmp, "slow.xml")
        cmd = [sys.executable, "-m", "pytest", "-m", "slow", "-q", "-p", "no:cacheprovider",
               f"--junitxml={report}", *argv]
        t0 = time.perf_counter()
        rc = subprocess.call(cmd, cwd=ROOT)
        wall = time.perf_counter() - t0
        rows = []
        if os.path.exists(report):
            for case in ET.parse(report).getroot().iter("testcase"):
                outcome = "passed"
                for tag in ("failure", "error", "skipped"):
                    if case.find(tag) is not None:
                        outcome = {"failure": "FAILED", "error": "ERROR", "skipped": "skipped"}[tag]
                name = case.get("classname", "").replace(".", "/") + ".py::" + case.get("name", "")
                rows.append((float(case.get("time", 0.0)), outcome, name))
    rows.sort(reverse=True)
    print(f"\n{'seconds':>9}  {'outcome':<8} test")
    for sec, outcome, name in rows:
        print(f"{sec:9.1f}  {outcome:<8} {name}")
    print(f"{sum(r[0] for r in rows):9.1f}  total over {len(rows)} slow tests (wall {wall:.0f} s)")
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
