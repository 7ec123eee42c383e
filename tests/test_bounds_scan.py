"""Issue 14, scans: workers die with their driver; a scan where every point fails exits non-zero;
a failed file creation leaves no .part; an unreachable Dask scheduler is one line."""

import os
import pathlib
import subprocess
import sys
import time

import pytest

from sgdisc import scan as sc
from sgdisc.cli import main

CHILD = ("import os, time\n"
         "from sgdisc.scan import _watch_driver\n"
         "_watch_driver(os.getppid())\n"
         "print('ready', flush=True)\n"
         "time.sleep(120)\n")
DRIVER = ("import os, subprocess, sys\n"
          "p = subprocess.Popen([sys.executable, '-c', sys.argv[1]], stdout=subprocess.PIPE, text=True)\n"
          "p.stdout.readline()\n"
          "print(p.pid, flush=True)\n"
          "os._exit(0)  # as abrupt as SIGKILL: no pool shutdown, no atexit\n")


def _alive(pid):
    try:
        state = pathlib.Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "\nState:\tZ" not in state  # a zombie has exited (its new parent may not reap it at once)


@pytest.mark.skipif(not pathlib.Path("/proc/self/status").exists(), reason="needs /proc")
def test_worker_exits_when_its_driver_dies():
    r = subprocess.run([sys.executable, "-c", DRIVER, CHILD], capture_output=True, text=True, timeout=300)
    pid = int(r.stdout.split()[-1])
    t0 = time.monotonic()
    while _alive(pid) and time.monotonic() - t0 < 20:
        time.sleep(0.1)
    assert not _alive(pid), "the worker outlived its driver"


@pytest.mark.extended  # end to end, run by .ci/run after the default suite (issue 13: default suite <= 6 min)
def test_every_point_failed_exits_1(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[scan]\nquantities = ["disc"]\n[axes]\nr_out_au = [0.5, 0.8]\n[fixed]\nmdot_msun_yr = 1e-7\n')
    assert main(["scan", str(cfg), "--out", str(tmp_path / "b.h5"), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "every point failed" in err and "invalid-input 2" in err


def test_huge_grid_refused_up_front_and_no_part_file(tmp_path, capsys, monkeypatch):
    cfg = tmp_path / "huge.toml"
    cfg.write_text('[scan]\nquantities = ["disc"]\n[axes]\nt_irr_k = [0.0, 10.0, 30.0]\n'
                   "mdot_msun_yr = { log_min = -8.0, log_max = -6.0, n = 100000 }\n"
                   "r_out_au = { min = 25.0, max = 200.0, n = 100000 }\n")
    assert main(["scan", str(cfg), "--out", str(tmp_path / "h.h5"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sgdisc scan: error: axes: ") and "3e+10 points" in err
    assert list(tmp_path.iterdir()) == [cfg]
    # a creation that fails midway (here: interrupted) removes its .part file
    small = sc.load_config('[scan]\nquantities = ["disc"]\n[axes]\nr_out_au = [50.0, 80.0]\n[fixed]\nmdot_msun_yr = 1e-7\n')

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(sc, "_fill_file", boom)
    with pytest.raises(KeyboardInterrupt):
        sc._create_file(str(tmp_path / "s.h5"), small)
    assert list(tmp_path.iterdir()) == [cfg]


def test_out_is_a_directory_is_one_line(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[scan]\nquantities = ["disc"]\n[axes]\nr_out_au = [50.0]\n[fixed]\nmdot_msun_yr = 1e-7\n')
    assert main(["scan", str(cfg), "--out", str(tmp_path), "--quiet"]) == 2
    assert "is a directory" in capsys.readouterr().err


def test_unreachable_dask_scheduler_is_one_line(tmp_path, capsys, monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.setattr(sc, "DASK_CONNECT_TIMEOUT_S", 2.0)
    cfg = tmp_path / "c.toml"
    cfg.write_text('[scan]\nquantities = ["disc"]\n[axes]\nr_out_au = [50.0]\n[fixed]\nmdot_msun_yr = 1e-7\n')
    rc = main(["scan", str(cfg), "--out", str(tmp_path / "d.h5"), "--dask", "tcp://127.0.0.1:9", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "--dask: cannot reach the Dask scheduler" in err
    assert not (tmp_path / "d.h5").exists()  # a new scan that computed nothing leaves no empty file
