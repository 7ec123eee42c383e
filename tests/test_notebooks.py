"""The tutorial notebooks in docs/tutorials execute from top to bottom (their own asserts included).

Each notebook runs in its own kernel, in a child process started as soon as collection has
selected the tests here (tests/conftest.py calls ``start_in_background``), one notebook after
another: the kernels work on the machine's second core while the rest of the suite runs (the
suite is mostly single-threaded tracing and compiling), and each test waits for its notebook."""

import concurrent.futures as cf
import glob
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NOTEBOOKS = sorted(glob.glob(os.path.join(ROOT, "docs", "tutorials", "*.ipynb")))
TIMEOUT_S = 600  # per cell, as nbclient counts it
# optional packages a notebook needs beyond the test extra's notebook runner (skip, not fail, without them)
NEEDS = {"04_frank_residuals.ipynb": ("frank",)}

RUNNER = """
import sys
import nbclient, nbformat
path, root, timeout = sys.argv[1], sys.argv[2], int(sys.argv[3])
nb = nbformat.read(path, as_version=4)
nbclient.NotebookClient(nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": root}}).execute()
errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.get("output_type") == "error"]
for o in errors:
    print(o.get("ename"), o.get("evalue"), file=sys.stderr)
sys.exit(1 if errors else 0)
"""

_pool = None
_futures = {}
_procs = []


def _execute(path):
    """Run one notebook in a fresh interpreter (and kernel): (return code, stderr)."""
    p = subprocess.Popen([sys.executable, "-c", RUNNER, path, ROOT, str(TIMEOUT_S)], cwd=ROOT,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    _procs.append(p)
    _, err = p.communicate()
    return p.returncode, err


def start_in_background(paths):
    """Queue these notebooks on one background worker (called once collection is done)."""
    global _pool
    if _pool is None:
        _pool = cf.ThreadPoolExecutor(1, thread_name_prefix="notebooks")
    for path in paths:
        if path not in _futures:
            _futures[path] = _pool.submit(_execute, path)


def stop_background():
    """Kill what still runs (an interrupted or failing session) and let the worker go."""
    for p in _procs:
        if p.poll() is None:
            p.kill()
    if _pool is not None:
        _pool.shutdown(wait=False, cancel_futures=True)


@pytest.mark.extended  # end to end, run by .ci/run after the default suite (issue 13: default suite <= 6 min)
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[os.path.basename(p) for p in NOTEBOOKS])
def test_notebook_executes(path):
    pytest.importorskip("nbformat")
    pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    for mod in NEEDS.get(os.path.basename(path), ()):
        pytest.importorskip(mod)
    start_in_background([path])  # no-op if conftest already queued it
    rc, err = _futures[path].result()
    assert rc == 0, err[-3000:]
