"""Scans: config validation, the disc quantity set against direct solves, failures recorded as
status codes, resume after a real SIGKILL giving the same file, and the ``sgdisc scan`` CLI."""

import hashlib
import os
import signal
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

import sgdisc
from sgdisc import scan as sc
from sgdisc.cli import main

BASE = """
[scan]
quantities = ["disc"]
chunk_size = 8
[axes]
mdot_msun_yr = { log_min = -8.0, log_max = -5.0, n = 5 }
r_out_au = [0.5, 50.0, 100.0, 200.0]
t_irr_k = [0.0, 30.0]
[disc]
preset = "hall2016"
n_radii = 64
"""


def file_content(path):
    """Every dataset (dtype, shape, bytes) and every attribute of an HDF5 file, by name."""
    out = {}
    with h5py.File(path, "r") as f:
        out["/"] = {k: repr(v) for k, v in f.attrs.items()}

        def visit(name, obj):
            attrs = {k: repr(v) for k, v in obj.attrs.items()}
            if isinstance(obj, h5py.Dataset):
                a = obj[...]
                out[name] = (str(a.dtype), a.shape, a.tobytes(), attrs)
            else:
                out[name] = attrs

        f.visititems(visit)
    return out


def sha256(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


# ---------------------------------------------------------------------------------------------
# a test quantity set that reads m and trapping, with a per-point failure; not vmappable
# ---------------------------------------------------------------------------------------------

def _arms_compute(points, options):
    m = np.asarray(points["m"])
    if np.any(m == 3):
        raise ZeroDivisionError("three arms are not allowed here")
    trap = np.asarray(points["trapping"])
    return {"pitch": options["scale"] / m + trap}, np.where(m > 4, 7, 0)


ARMS = sc.register_quantity_set(sc.QuantitySet(
    name="test_arms", quantities=(sc.Quantity("pitch", "rad"),), parameters=("m", "trapping"),
    compute=_arms_compute, vmappable=False, status_codes={0: "ok", 7: "many-arms"}, options={"scale": 1.0},
), replace=True)


def _flaky_disc_compute(points, options):
    """The disc set, but raising for any batch that holds Mdot > 1e-6 (vmappable: the scan must
    isolate the failing points by retrying point by point)."""
    if np.any(np.asarray(points["mdot_msun_yr"]) > 1e-6):
        raise RuntimeError("solver exploded")
    return sc.DISC_SET.compute(points, options)


FLAKY = sc.register_quantity_set(sc.QuantitySet(
    name="test_flaky_disc", quantities=sc.DISC_SET.quantities, parameters=sc.DISC_SET.parameters,
    compute=_flaky_disc_compute, vmappable=True, status_codes=sc.DISC_SET.status_codes,
    options=sc.DISC_SET.options,
), replace=True)


PLUGIN_SRC = textwrap.dedent("""
    # A stand-in for a later stage's module: registers a quantity set and a parameter on import.
    import jax.numpy as jnp
    from sgdisc import scan as sc

    sc.register_parameter(sc.Parameter("incl_deg", "deg", minimum=0.0, default=30.0), replace=True)

    def point(p, opts):
        v = opts["scale"] * p["index"] + p["mdot_msun_yr"] * 1e7 + jnp.cos(jnp.deg2rad(p["incl_deg"]))
        return {"tag": v, "odd": (p["index"] % 2) == 1}, jnp.where(p["index"] % 5 == 0, 1, 0)

    def die(points, options):  # a worker process that dies mid-chunk (segfault, OOM kill, ...)
        import multiprocessing, os
        if multiprocessing.parent_process() is not None and 13 in points["index"]:
            os._exit(3)
        return {"x": points["index"] * 1.0}, points["index"] * 0

    DIE = sc.register_quantity_set(sc.QuantitySet(
        name="plugin_die", quantities=(sc.Quantity("x", ""),), parameters=("m",), compute=die,
        vmappable=False, needs_index=True), replace=True)

    SET = sc.register_quantity_set(sc.QuantitySet(
        name="plugin_set", quantities=(sc.Quantity("tag", ""), sc.Quantity("odd", "", "bool")),
        parameters=("mdot_msun_yr", "incl_deg"), compute=sc.vmapped(point), vmappable=True, needs_index=True,
        status_codes={0: "ok", 1: "fifth"}, options={"scale": 2.0}), replace=True)
""")


@pytest.fixture
def plugin_module(tmp_path, monkeypatch):
    """A module 'sgdisc_test_plugin' importable from a temporary directory (also by spawned workers)."""
    d = tmp_path / "plugin"
    d.mkdir()
    (d / "sgdisc_test_plugin.py").write_text(PLUGIN_SRC)
    monkeypatch.syspath_prepend(str(d))
    yield "sgdisc_test_plugin"
    sys.modules.pop("sgdisc_test_plugin", None)


PLUGIN_CFG = BASE.replace('quantities = ["disc"]\nchunk_size = 8',
                          'quantities = ["disc", "plugin_set"]\nchunk_size = 6\nplugins = ["sgdisc_test_plugin"]')
PLUGIN_CFG += "[plugin_set]\nscale = 0.5\n[fixed]\nincl_deg = 60.0\n"


def test_plugin_set_vmapped_with_index(plugin_module, tmp_path):
    """A set registered by another module (scan.plugins) plugs in unchanged: vmapped, with the
    flat index, padding of the last chunk (40 = 6 x 6 + 4) and its own status codes."""
    rep = sc.run_scan(PLUGIN_CFG, tmp_path / "p.h5", progress=False)
    d = sc.read_scan(tmp_path / "p.h5")
    idx = np.arange(40).reshape(5, 4, 2)
    M = np.broadcast_to(d.axes["mdot_msun_yr"][:, None, None], idx.shape)
    np.testing.assert_allclose(d["tag"], 0.5 * idx + M * 1e7 + np.cos(np.deg2rad(60.0)), rtol=1e-14)
    np.testing.assert_array_equal(d["odd"], idx % 2 == 1)
    np.testing.assert_array_equal(d["plugin_set/status"], np.where(idx % 5 == 0, 1, 0))
    assert rep.status_counts["plugin_set"] == {"ok": 32, "fifth": 8}
    assert d.config["fixed"]["incl_deg"] == 60.0 and d.config["plugin_set"] == {"scale": 0.5}
    with pytest.raises(ValueError, match="^axes.incl_deg"):
        sc.load_config(PLUGIN_CFG.replace("incl_deg = 60.0", "").replace("t_irr_k = [0.0, 30.0]",
                                                                         "incl_deg = [-5.0, 30.0]"))


# ---------------------------------------------------------------------------------------------
# config
# ---------------------------------------------------------------------------------------------

def _with(body, **tables):
    """BASE with whole tables replaced/added: _with(axes='r_out_au = [1.0]')."""
    import tomllib

    doc = tomllib.loads(BASE)
    text = ""
    for name in dict.fromkeys([*doc, *tables]):
        if name in tables:
            if tables[name] is not None:
                text += f"[{name}]\n{tables[name]}\n"
        else:
            text += f"[{name}]\n" + sc.config_to_toml({name: doc[name]}).split("\n", 1)[1]
    return text + body


@pytest.mark.parametrize("text, key", [
    (_with("[foo]\nx = 1\n"), "foo"),
    (_with("", scan='quantities = ["disc"]\nchunks = 4'), "scan.chunks"),
    (_with("", scan='quantities = ["nope"]'), "scan.quantities"),
    (_with("", scan="chunk_size = 0"), "scan.chunk_size"),
    (_with("", scan='plugins = ["no_such_module_xyz"]'), "scan.plugins"),
    (_with("", axes="mdot = [1e-7]\nr_out_au = [100.0]"), "axes.mdot"),
    (_with("", axes="mdot_msun_yr = { log_min = -8, log_max = -6 }\nr_out_au = [100.0]"), "axes.mdot_msun_yr"),
    (_with("", axes="mdot_msun_yr = { log_min = -8, log_max = -6, n = 3, step = 1 }\nr_out_au = [100.0]"),
     "axes.mdot_msun_yr.step"),
    (_with("", axes="mdot_msun_yr = [1e-7]\nr_out_au = [-1.0, 10.0]"), "axes.r_out_au[0]"),
    (_with("", axes="mdot_msun_yr = [1e-7]\nr_out_au = { min = 10, max = 5, n = 3 }"), "axes.r_out_au.max"),
    (_with("", axes="mdot_msun_yr = [1e-7]\nr_out_au = { min = 10, max = 50, n = 0 }"), "axes.r_out_au.n"),
    (_with("", axes="mdot_msun_yr = [1e-7]\nr_out_au = [100.0]\nt_irr_k = [10.0, 10.0]"), "axes.t_irr_k"),
    (_with("", axes="mdot_msun_yr = [1e-7]\nr_out_au = [100.0]\nt_irr_k = [true]"), "axes.t_irr_k[0]"),
    (_with("", axes="mdot_msun_yr = [1e-7]\nr_out_au = [100.0]\nfreq_ghz = [220.0, 680.0]"), "axes.freq_ghz"),
    (_with("", axes=None), "axes"),
    (_with("", axes="mdot_msun_yr = [1e-7]", fixed="t_irr_k = 5.0"), "fixed.r_out_au"),
    (_with("[fixed]\nt_irr_k = -3.0\n"), "fixed.t_irr_k"),
    (_with("[fixed]\nmstar_msun = \"one\"\n"), "fixed.mstar_msun"),
    (_with("[fixed]\nr_out_au = 100.0\n"), "fixed.r_out_au"),
    (_with("[fixed]\nmass = 1.0\n"), "fixed.mass"),
    (_with("", disc='preset = "foo"'), "disc.preset"),
    (_with("", disc="n_radii = 1"), "disc.n_radii"),
    (_with("", disc="n_radii = 64.0"), "disc.n_radii"),
    (_with("", disc="nradii = 64"), "disc.nradii"),
    ("[scan\nquantities = 1", "config"),
    (_with("", scan='quantities = ["test_arms"]', axes="m = { min = 1, max = 4, n = 3 }", disc=None), "axes.m"),
    (_with("", scan='quantities = ["test_arms"]', axes="trapping = { min = 0, max = 1, n = 2 }", disc=None),
     "axes.trapping"),
    (_with("", scan='quantities = ["test_arms"]', axes="trapping = [false, true]", disc=None, test_arms="scale = \"x\""),
     "test_arms.scale"),
])
def test_bad_config_names_the_key(text, key):
    with pytest.raises(ValueError) as exc:
        sc.load_config(text)
    assert str(exc.value).startswith(key), str(exc.value)


def test_config_canonical_roundtrip_and_axes():
    cfg = sc.load_config(BASE)
    assert cfg.shape == (5, 4, 2) and cfg.n_points == 40 and cfg.n_chunks == 5
    np.testing.assert_allclose(cfg.axes[0].values, [1e-8, 10**-7.25, 10**-6.5, 10**-5.75, 1e-5], rtol=1e-15)
    assert cfg.fixed == {"alpha_visc": 0.01, "mstar_msun": 1.0, "r_in_au": 1.0}  # defaults filled in
    assert cfg.options["disc"] == {"preset": "hall2016", "n_radii": 64}
    again = sc.load_config(cfg.toml)  # the stored text reproduces the config exactly
    assert again.toml == cfg.toml
    for a, b in zip(cfg.axes, again.axes):
        assert a.name == b.name and a.values.tobytes() == b.values.tobytes()
    import tomllib

    assert sc.load_config(tomllib.loads(BASE)).toml == cfg.toml  # a dict is accepted too
    # C order over the axes as listed: the last axis (t_irr_k) varies fastest
    p = cfg.chunk_points(0)
    assert list(p["t_irr_k"][:4]) == [0.0, 30.0, 0.0, 30.0] and list(p["r_out_au"][:4]) == [0.5, 0.5, 50.0, 50.0]


@pytest.mark.parametrize("a, b", [(0, 240), (3, 97), (17, 18), (5, 60), (0, 1), (59, 240)])
def test_flat_slabs_cover_range_once(a, b):
    shape = (4, 6, 10)
    hits = np.zeros(shape, dtype=int)
    flat = np.arange(np.prod(shape)).reshape(shape)
    for sel, off, shp in sc._flat_slabs(shape, a, b):
        hits[sel] += 1
        np.testing.assert_array_equal(flat[sel].reshape(-1), np.arange(a + off, a + off + np.prod(shp)))
    assert np.array_equal(hits.reshape(-1), (np.arange(hits.size) >= a) & (np.arange(hits.size) < b))


# ---------------------------------------------------------------------------------------------
# the disc set
# ---------------------------------------------------------------------------------------------

def test_disc_set_matches_direct_solves(tmp_path):
    out = tmp_path / "s.h5"
    rep = sc.run_scan(BASE, out, progress=False)
    assert rep.n_computed == 40 and rep.n_missing == 0
    d = sc.read_scan(out)
    assert d.done.all() and d.units["disc/q"] == "" and d.units["r_out_au"] == "au"
    mdot, r_out, t_irr = (d.axes[k] for k in ("mdot_msun_yr", "r_out_au", "t_irr_k"))
    M, R, T = np.meshgrid(mdot, r_out, t_irr, indexing="ij")
    valid = R > 1.0
    prof = sgdisc.solve_disc(M[valid], R[valid], t_irr=T[valid], preset="hall2016", n_radii=64)
    np.testing.assert_allclose(d["q"][valid], np.asarray(sgdisc.mass_ratio(prof)), rtol=1e-12)
    np.testing.assert_array_equal(d["fragments"][valid], np.asarray(sgdisc.fragments(prof)))
    np.testing.assert_allclose(d["r_frag_au"][valid], np.asarray(sgdisc.fragmentation_radius(prof)) / sgdisc.constants.AU,
                               rtol=1e-12)
    a_g = np.max(np.asarray(prof.alpha_grav), axis=-1)
    np.testing.assert_allclose(d["spiral_amplitude_max"][valid], np.sqrt(a_g), rtol=1e-12)
    # r_out = 0.5 au < r_in = 1 au: recorded as invalid input, NaN values, never a crash
    assert np.all(d["disc/status"][~valid] == sc.STATUS_INVALID_INPUT) and np.all(np.isnan(d["q"][~valid]))
    assert np.all(d["disc/status"][valid] == 0)
    # the physics the map must show: q grows with Mdot until the disc fragments (and is truncated);
    # 30 K irradiation makes the coolest discs irradiation-dominated at every radius
    q, frag = d["q"][:, 1:, :], d["fragments"][:, 1:, :]
    both_whole = ~frag[1:] & ~frag[:-1]
    assert both_whole.sum() >= 12 and np.all(np.diff(q, axis=0)[both_whole] > 0)
    assert frag[-1].all() and not frag[0].any()
    assert np.all(d["irradiated_fraction"][:, 1:, 0] == 0) and np.all(d["irradiated_fraction"][0, 1:, 1] == 1)
    assert rep.status_counts["disc"] == {"invalid-input": 10, "ok": 30}


def test_no_root_points_are_flagged(tmp_path):
    text = _with("", axes="mdot_msun_yr = [1e-12, 1e-7]\nr_out_au = [100.0]")
    rep = sc.run_scan(text, tmp_path / "nr.h5", progress=False)
    d = sc.read_scan(tmp_path / "nr.h5")
    # Mdot = 1e-12 with T_irr = 0: no root at any radius, a named status of its own (issue 14)
    assert list(d["disc/status"][:, 0]) == [sc.DISC_STATUS_NO_SOLUTION, sc.DISC_STATUS_OK]
    assert rep.status_counts["disc"] == {"ok": 1, "no-solution": 1}


# ---------------------------------------------------------------------------------------------
# failures
# ---------------------------------------------------------------------------------------------

def test_exceptions_become_status_codes(tmp_path):
    text = _with("", scan='quantities = ["test_flaky_disc", "test_arms"]\nchunk_size = 4',
                 axes="mdot_msun_yr = { log_min = -8.0, log_max = -5.0, n = 4 }\nm = [2, 3, 5]\ntrapping = [false, true]",
                 fixed="r_out_au = 100.0", disc=None, test_flaky_disc="preset = \"hall2016\"\nn_radii = 64",
                 test_arms="scale = 2.0")
    rep = sc.run_scan(text, tmp_path / "f.h5", progress=False)
    assert rep.n_missing == 0
    d = sc.read_scan(tmp_path / "f.h5")
    mdot = d.axes["mdot_msun_yr"]
    st = d["test_flaky_disc/status"]
    bad = mdot > 1e-6
    assert np.all(st[bad] == sc.STATUS_EXCEPTION) and np.all(np.isnan(d["test_flaky_disc/q"][bad]))
    assert np.all(st[~bad] == 0) and np.all(np.isfinite(d["test_flaky_disc/q"][~bad]))
    # the non-vmappable set: m = 3 raises (status -2), m = 5 carries its own code 7, values kept
    st2, pitch = d["test_arms/status"], d["test_arms/pitch"]
    assert np.all(st2[:, 1] == sc.STATUS_EXCEPTION) and np.all(np.isnan(pitch[:, 1]))
    assert np.all(st2[:, 0] == 0) and np.all(st2[:, 2] == 7)
    np.testing.assert_allclose(pitch[:, 0, :], np.broadcast_to([1.0, 2.0], (4, 2)))
    np.testing.assert_allclose(pitch[:, 2, :], np.broadcast_to([0.4, 1.4], (4, 2)))
    msgs = {e[2] for e in rep.errors}
    assert rep.n_errors == len(rep.errors) == 6 * bad.sum() + 8  # one error per failing point (3 m x 2 trapping per mdot)
    assert "RuntimeError: solver exploded" in msgs and "ZeroDivisionError: three arms are not allowed here" in msgs
    assert rep.status_counts["test_arms"] == {"exception": 8, "ok": 8, "many-arms": 8}


# ---------------------------------------------------------------------------------------------
# resume after a kill
# ---------------------------------------------------------------------------------------------

KILLER = textwrap.dedent("""
    import os, signal, sys
    import sgdisc.scan as sc
    real = sc._write_flat
    n_done = [0]
    def write_flat(ds, shape, a, values):
        if ds.name == "/done":
            n_done[0] += 1
            if n_done[0] == 3:  # chunk 2's values are on disk, its done flags are not
                os.kill(os.getpid(), signal.SIGKILL)
        real(ds, shape, a, values)
    sc._write_flat = write_flat
    sc.run_scan(sys.argv[1], sys.argv[2], progress=False)
""")


def test_resume_after_sigkill_is_identical(tmp_path):
    cfg_path = tmp_path / "scan.toml"
    cfg_path.write_text(BASE)
    ref = tmp_path / "ref.h5"
    sc.run_scan(cfg_path, ref, progress=False)
    part = tmp_path / "part.h5"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": os.pathsep.join([root, *filter(None, [os.environ.get("PYTHONPATH")])])}
    proc = subprocess.run([sys.executable, "-c", KILLER, str(cfg_path), str(part)], capture_output=True, text=True,
                          timeout=120, env=env, cwd=root)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    d = sc.read_scan(part)  # the killed file is readable
    assert d.done.sum() == 16  # chunks 0 and 1 survived; chunk 2 has values but is not marked done
    with pytest.raises(ValueError, match="^resume: the config differs"):
        sc.run_scan(_with("", disc='preset = "physical"\nn_radii = 64'), part, resume=True, progress=False)
    with pytest.raises(ValueError, match="^out: .* exists"):
        sc.run_scan(cfg_path, part, progress=False)
    rep = sc.run_scan(cfg_path, part, resume=True, progress=False)
    assert rep.n_computed == 40 - 16 and rep.n_missing == 0
    assert file_content(part) == file_content(ref)
    assert sha256(part) == sha256(ref)  # every dataset is allocated at creation: byte-identical files
    rep = sc.run_scan(cfg_path, part, resume=True, progress=False)  # nothing left to do
    assert rep.n_computed == 0 and sha256(part) == sha256(ref)


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------

def test_cli_scan_resume_and_errors(tmp_path, capsys):
    cfg_path = tmp_path / "scan.toml"
    cfg_path.write_text(BASE)
    out = tmp_path / "cli.h5"
    assert main(["scan", str(cfg_path), "--out", str(out), "--quiet"]) == 0
    assert capsys.readouterr().out == ""
    assert sc.read_scan(out).done.all()
    assert capsys.readouterr().err == ""  # --quiet: no progress bar either
    assert main(["scan", str(cfg_path), "--out", str(out), "--resume"]) == 0
    cap = capsys.readouterr()
    assert "0 computed now" in cap.out and "invalid-input 10, ok 30" in cap.out
    assert "40/40" in cap.err and "pt/s" in cap.err  # the tqdm bar: count and rate
    assert main(["scan", str(cfg_path), "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text(BASE.replace("n = 5", "n = -5"))
    assert main(["scan", str(bad), "--out", str(tmp_path / "x.h5")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sgdisc scan: error: axes.mdot_msun_yr.n") and err.count("\n") == 1
    assert main(["scan", str(cfg_path), "--out", str(tmp_path / "y.h5"), "--backend", "local", "--dask",
                 "tcp://127.0.0.1:1"]) == 2
    assert "--dask" in capsys.readouterr().err


def test_example_config_is_valid():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    cfg = sc.load_config(os.path.join(root, "examples", "scan_disc.toml"))
    assert cfg.quantities == ("disc",) and cfg.n_points > 0
