"""What ``sgdisc run`` writes (sgdisc.pipeline): the run id, the atomic output directory and the files
of a run -- sky_<freq>GHz.fits, obs_<freq>GHz.fits, vis_<freq>GHz.npz / .uvfits (uv mode),
preview_<freq>GHz.png, model.h5 (with the temperatures) and summary.json (docs/detect.md)."""

from __future__ import annotations

import json
import os
import pathlib
import socket

import numpy as np

__all__ = ["RUN_MARKER", "run_id", "json_default", "prepare_out", "commit_out", "write_frequency", "write_model",
           "write_summary"]

RUN_MARKER = ".sgdisc_run"  # written into every run directory: --overwrite replaces only such directories


def json_default(o):
    """json.dumps' ``default`` for numpy scalars and arrays (anything else as its str)."""
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.bool_):
        return bool(o)
    return str(o)


def run_id(cfg: dict) -> str:
    """The run's id: sha256 of the validated config (canonical JSON) and the sgdisc version, 16 hex digits."""
    import hashlib

    from . import __version__

    text = json.dumps(cfg, sort_keys=True, default=json_default) + "\n" + __version__
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def prepare_out(out: pathlib.Path, overwrite: bool) -> pathlib.Path:
    """Check the output directory and create the temporary sibling the run writes into."""
    import tempfile

    where = f"output.dir: {str(out)!r}"
    if out.exists() and not out.is_dir():
        raise ValueError(f"{where} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise ValueError(f"{where} is not empty (an earlier run?); pass --overwrite to replace it, or choose "
                             "another directory")
        if not ((out / RUN_MARKER).is_file() or (out / "summary.json").is_file()):
            raise ValueError(f"{where} holds files that are not an sgdisc run: not replaced even with --overwrite; "
                             "choose another directory")
    parent = out.resolve().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        remove_stale_parts(parent, out.name)
        return pathlib.Path(tempfile.mkdtemp(prefix=f".{out.name}.part-{_HOST}-{os.getpid()}-", dir=parent))
    except OSError as exc:
        raise ValueError(f"{where}: cannot write in {str(parent)!r} ({exc.strerror or exc})") from None


_HOST = "".join(c if c.isalnum() else "_" for c in socket.gethostname()) or "host"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def remove_stale_parts(parent: pathlib.Path, name: str) -> list:
    """Remove the temporary ``.<name>.part-<host>-<pid>-*`` directories of runs on this host whose
    process no longer exists (a run killed by SIGKILL or the out-of-memory killer cannot clean up
    after itself); a live run's, another host's, or an unparseable one is left alone."""
    import shutil

    removed = []
    for p in parent.glob(f".{name}.part-{_HOST}-*"):
        pid = p.name[len(f".{name}.part-{_HOST}-"):].split("-", 1)[0]
        if p.is_dir() and pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed


def commit_out(tmp: pathlib.Path, out: pathlib.Path) -> None:
    """Move the finished run into place: the old directory (if any) aside, the new one in, the old one removed."""
    import shutil

    (tmp / RUN_MARKER).write_text("sgdisc run output; replaced as a whole by `sgdisc run --overwrite`\n")
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp's 0700 -> a normal directory's mode
    old = None
    if out.exists():
        old = out.with_name(f".{out.name}.old-{tmp.name.rsplit('-', 1)[-1]}")
        out.rename(old)
    tmp.rename(out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_frequency(out: pathlib.Path, fr, rid=None) -> None:
    """One frequency's files: the sky model and the observation (FITS), in uv mode the visibilities
    (npz for ``sgdisc fit --uv``, UVFITS for CASA / pyuvdata); ``rid``: the run id they carry."""
    from .observe import write_observation, write_sky_model

    tag, obs = fr.tag, fr.obs
    write_sky_model(out / f"sky_{tag}.fits", fr.sky, object_name="sgdisc run")
    write_observation(out / f"obs_{tag}.fits", obs, run_id=rid)
    if obs.mode == "uv":  # the visibilities, for `sgdisc fit --uv`
        from . import fit as _fit

        _fit.write_vis_data(out / f"vis_{tag}.npz", _fit.vis_data_from_observation(obs), run_id=rid)
        from .observe import uvfits as _uvfits  # the same visibilities as UVFITS (CASA, pyuvdata)

        _uvfits.write_uvfits(out / f"vis_{tag}.uvfits", _uvfits.from_observation(obs, object_name="sgdisc run"))
        if rid:  # the run id, as in the image (sgdisc fit checks they match)
            from astropy.io import fits as _afits

            _afits.setval(out / f"vis_{tag}.uvfits", "SGRUNID", value=str(rid),
                          comment="sgdisc run id (config + version hash)")


def write_model(out: pathlib.Path, model, temperature, t_model: str) -> None:
    """model.h5 (sgdisc.io.write_model) with the dust temperatures [K] (one species if all are equal)."""
    import h5py

    from . import io

    io.write_model(model, out / "model.h5")
    with h5py.File(out / "model.h5", "a") as h:
        ds = h.create_dataset("temperature", data=temperature[:1] if np.allclose(temperature, temperature[:1]) else temperature)
        ds.attrs["units"] = "K"
        ds.attrs["model"] = t_model


def write_summary(out: pathlib.Path, summary: dict) -> None:
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=json_default))
