"""The serial, local-process and Dask backends write the same file, bit for bit."""

import hashlib

import numpy as np
import pytest

from sgdisc import scan as sc
from sgdisc.cli import main

from test_scan import BASE, PLUGIN_CFG, file_content, plugin_module  # noqa: F401 (fixture)


def _distributed():
    return pytest.importorskip("distributed")  # the dask backend's one dependency


def sha256(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


@pytest.fixture(scope="module")
def serial_ref(tmp_path_factory):
    path = tmp_path_factory.mktemp("scan") / "serial.h5"
    sc.run_scan(BASE, path, backend="serial", progress=False)
    return path


@pytest.fixture(scope="module")
def cluster():
    distributed = _distributed()
    # a real TCP scheduler on the loopback interface, workers as threads of this process (cheap)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as c:
        yield c


@pytest.mark.extended  # end to end, run by .ci/run after the default suite (issue 13: default suite <= 6 min)
def test_local_processes_identical(plugin_module, tmp_path):
    """Spawned worker processes, with a plugin set that the workers must import themselves."""
    ref = tmp_path / "serial.h5"
    sc.run_scan(PLUGIN_CFG, ref, backend="serial", progress=False)
    out = tmp_path / "local.h5"
    rep = sc.run_scan(PLUGIN_CFG, out, backend="local", workers=2, progress=False)
    assert rep.n_computed == 40 and rep.n_missing == 0 and not rep.errors
    assert file_content(out) == file_content(ref)
    assert sha256(out) == sha256(ref)


def test_dask_own_local_cluster_identical(serial_ref, tmp_path):
    _distributed()
    out = tmp_path / "dask.h5"
    rep = sc.run_scan(BASE, out, backend="dask", workers=2, dask_processes=False, progress=False)
    assert rep.n_computed == 40 and rep.n_missing == 0
    assert file_content(out) == file_content(serial_ref)
    assert sha256(out) == sha256(serial_ref)


def test_dask_scheduler_address_and_resume_across_backends(serial_ref, cluster, tmp_path, capsys):
    """--dask tcp://host:port (what a dask-jobqueue user passes), resuming a serial scan on Dask."""
    addr = cluster.scheduler_address
    assert addr.startswith("tcp://127.0.0.1:")
    cfg_path = tmp_path / "scan.toml"
    cfg_path.write_text(BASE)
    out = tmp_path / "cli.h5"
    assert main(["scan", str(cfg_path), "--out", str(out), "--dask", addr, "--quiet"]) == 0
    assert file_content(out) == file_content(serial_ref) and sha256(out) == sha256(serial_ref)
    # two chunks written serially (as an interrupted scan leaves them), the rest on the cluster
    half = tmp_path / "half.h5"
    cfg = sc.load_config(BASE)
    sc._create_file(str(half), cfg)
    for k in (0, 3):
        sc._write_chunk(str(half), cfg, sc.compute_chunk(sc._plan_payload(cfg, k)))
    rep = sc.run_scan(cfg, half, resume=True, backend="dask", dask_address=addr, progress=False)
    assert rep.n_computed == 40 - 16
    assert sha256(half) == sha256(serial_ref)


@pytest.mark.extended  # end to end, run by .ci/run after the default suite (issue 13: default suite <= 6 min)
def test_dead_worker_leaves_points_missing_not_a_crash(plugin_module, tmp_path, capsys):
    """A worker process that dies (os._exit in the middle of chunk 2) breaks the pool: the chunks
    caught in it are retried one at a time in fresh pools, chunk 2 (which kills every worker) is
    recorded after MAX_CHUNK_RETRIES and the rest of the scan completes (issue 14: one dead worker
    used to lose every later chunk); the CLI exits with status 1 for the missing points."""
    cfg = tmp_path / "die.toml"
    cfg.write_text('[scan]\nquantities = ["plugin_die"]\nchunk_size = 6\nplugins = ["sgdisc_test_plugin"]\n'
                   "[axes]\nm = { min = 1, max = 40, n = 40 }\n")
    out = tmp_path / "die.h5"
    assert main(["scan", str(cfg), "--out", str(out), "--backend", "local", "--workers", "1"]) == 1
    text = capsys.readouterr().out
    assert "missing" in text and "--resume" in text
    d = sc.read_scan(out)
    assert not d.done[12:18].any() and d.done.sum() == 34  # chunk 2 lost, every other chunk in
    assert np.all(d["plugin_die/status"][~d.done] == sc.STATUS_NOT_COMPUTED)
    np.testing.assert_array_equal(d["x"][d.done], np.arange(40)[d.done])
