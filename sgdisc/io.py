"""Storage of a :class:`sgdisc.structure.DiscModel`: HDF5 (exact round trip, units as
attributes) and RADMC-3D input files for cross-checks with RADMC-3D 2.0.

HDF5 layout (every dataset carries a ``units`` attribute, cgs):

- ``/grid``: r_walls [cm], theta_walls [rad], phi_walls [rad]; attribute ``mirror``.
- ``/gas/rho`` [g cm^-3] (n_r, n_theta, n_phi); ``/dust/rho`` [g cm^-3] (n_dust, ...),
  ``/dust/a_walls``, ``/dust/a_centres`` [cm].
- ``/profile/<field>``: the 1D ``DiscProfile`` fields and scalars.
- ``/params/spiral``, ``/params/dust``: attributes (a [cm], a_min/a_max [cm], ...).
- ``/info``: attributes (masses [g], diagnostics).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import h5py
import jax.numpy as jnp
import numpy as np

from . import constants as const
from . import radmc_io
from .disc import DiscProfile, _PROFILE_FIELDS, _PROFILE_SCALARS
from .dust import DustParams, load_opacity_table
from .grid import SphericalGrid
from .structure import DiscModel, SpiralParams

__all__ = ["write_model", "read_model", "export_radmc3d", "PROFILE_UNITS", "FORMAT_NAME"]

FORMAT_NAME = "sgdisc-disc-model"
FORMAT_VERSION = 1

PROFILE_UNITS = {
    "r": "cm", "omega": "s-1", "sigma": "g cm-2", "cs": "cm s-1", "temperature": "K",
    "gamma": "", "mu": "", "h": "cm", "h_sg": "cm", "rho0": "g cm-3", "kappa": "cm2 g-1",
    "tau": "", "cooling": "erg cm-2 s-1", "t_cool": "s", "beta": "", "alpha_grav": "",
    "alpha": "", "toomre_q": "", "regime": "", "status": "",
    "mdot": "g s-1", "mstar": "g", "t_irr": "K", "r_in": "cm", "r_out": "cm",
    "alpha_visc": "", "alpha_crit": "",
}
SPIRAL_UNITS = {"m": "", "a": "cm", "b": "", "beta_fixed": "", "amplitude": ""}
DUST_UNITS = {"a_min": "cm", "a_max": "cm", "q": "", "rho_s": "g cm-3", "dust_to_gas": "",
              "trap_peak": "", "trap_trough": "", "n_dust": "", "mode": "", "drag": ""}


def _dset(group, name, data, units):
    d = group.create_dataset(name, data=np.asarray(data))
    d.attrs["units"] = units
    return d


def write_model(model: DiscModel, path) -> None:
    """Write ``model`` to an HDF5 file (overwritten). Read back exactly by :func:`read_model`."""
    path = pathlib.Path(path)
    if not path.parent.is_dir():
        raise ValueError(f"path: directory {str(path.parent)!r} does not exist")
    with h5py.File(path, "w") as f:
        f.attrs["format"] = FORMAT_NAME
        f.attrs["format_version"] = FORMAT_VERSION
        g = f.create_group("grid")
        _dset(g, "r_walls", model.grid.r_walls, "cm")
        _dset(g, "theta_walls", model.grid.theta_walls, "rad")
        _dset(g, "phi_walls", model.grid.phi_walls, "rad")
        g.attrs["mirror"] = bool(model.grid.mirror)
        g.attrs["theta_convention"] = "theta from +z; midplane at pi/2; cell arrays (n_r, n_theta, n_phi)"
        _dset(f.create_group("gas"), "rho", model.rho_gas, "g cm-3")
        d = f.create_group("dust")
        _dset(d, "rho", model.rho_dust, "g cm-3")
        _dset(d, "a_walls", model.a_walls, "cm")
        _dset(d, "a_centres", model.a_centres, "cm")
        p = f.create_group("profile")
        for name in _PROFILE_FIELDS + _PROFILE_SCALARS:
            _dset(p, name, np.asarray(getattr(model.profile, name)), PROFILE_UNITS[name])
        par = f.create_group("params")
        for gname, obj, units in (("spiral", model.spiral, SPIRAL_UNITS), ("dust", model.dust, DUST_UNITS)):
            gg = par.create_group(gname)
            for fld in dataclasses.fields(obj):
                gg.attrs[fld.name] = getattr(obj, fld.name)
            gg.attrs["units"] = json.dumps(units)
        info = f.create_group("info")
        for k, v in model.info.items():
            info.attrs[k] = v
        info.attrs["units"] = json.dumps({"mass_gas": "g", "mass_dust": "g", "mass_gas_analytic": "g"})


def _attr(v):
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


def read_model(path) -> DiscModel:
    """Read a model written by :func:`write_model` (bit-identical arrays and parameters)."""
    with h5py.File(path, "r") as f:
        if _attr(f.attrs.get("format")) != FORMAT_NAME:
            raise ValueError(f"{path}: not an sgdisc model file (format attribute missing)")
        g = f["grid"]
        grid = SphericalGrid(g["r_walls"][()], g["theta_walls"][()], g["phi_walls"][()],
                             mirror=bool(g.attrs["mirror"]))
        rho_gas = f["gas/rho"][()]
        rho_dust = f["dust/rho"][()]
        a_walls = f["dust/a_walls"][()]
        a_centres = f["dust/a_centres"][()]
        prof = DiscProfile(**{n: jnp.asarray(f["profile"][n][()]) for n in _PROFILE_FIELDS + _PROFILE_SCALARS})
        sp = {k: _attr(v) for k, v in f["params/spiral"].attrs.items() if k != "units"}
        du = {k: _attr(v) for k, v in f["params/dust"].attrs.items() if k != "units"}
        info = {k: _attr(v) for k, v in f["info"].attrs.items() if k != "units"}
    return DiscModel(grid=grid, rho_gas=rho_gas, rho_dust=rho_dust, a_walls=a_walls,
                     a_centres=a_centres, profile=prof, spiral=SpiralParams(**sp),
                     dust=DustParams(**du), info=info)


def export_radmc3d(model: DiscModel, directory, *, teff: float = 4000.0, rstar_rsun: float = 2.0,
                   lam_um=None, nphot: int = 1_000_000, scattering_mode_max: int = 1,
                   options: dict | None = None) -> list[str]:
    """Write RADMC-3D 2.0 input files for ``model`` into ``directory`` (created if missing).

    Files: amr_grid.inp, dust_density.inp (one species per size bin), dustopac.inp,
    dustkappa_sgdisc_aNN.inp (kabs, ksca, g per bin from the shipped D03 Mie table; iformat 3),
    stars.inp (one blackbody star, T_eff [K], R_* [R_sun], M_* from the profile),
    wavelength_micron.inp (the opacity table wavelengths unless ``lam_um``) and radmc3d.inp
    (nphot, scattering_mode_max, plus ``options``). Returns the file names written.
    """
    d = pathlib.Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    table = load_opacity_table()
    kabs, ksca, g, lam_tab = model.dust_opacities(table)
    names = [f"sgdisc_a{i:02d}" for i in range(model.n_dust)]
    written = []
    radmc_io.write_amr_grid(d / "amr_grid.inp", model.grid)
    radmc_io.write_dust_density(d / "dust_density.inp", model.rho_dust)
    written += ["amr_grid.inp", "dust_density.inp"]
    for i, nm in enumerate(names):
        header = (f"sgdisc size bin {i}: a = {model.a_walls[i] * 1e4:.6g} - {model.a_walls[i + 1] * 1e4:.6g} um, "
                  f"q = {model.dust.q:g}, rho_s = {model.dust.rho_s:g} g/cm^3\n"
                  "Draine (2003) astrosilicate, bin-integrated Mie (sgdisc/data/dust/PROVENANCE.md)")
        radmc_io.write_dustkappa(d / f"dustkappa_{nm}.inp", lam_tab, kabs[i], ksca[i], g[i], header=header)
        written.append(f"dustkappa_{nm}.inp")
    radmc_io.write_dustopac(d / "dustopac.inp", names)
    lam = np.asarray(lam_tab if lam_um is None else lam_um, dtype=np.float64)
    radmc_io.write_stars(d / "stars.inp", rstar_rsun * const.R_SUN, float(model.profile.mstar), lam, teff)
    radmc_io.write_wavelength_micron(d / "wavelength_micron.inp", lam)
    opts = {"nphot": int(nphot), "scattering_mode_max": int(scattering_mode_max), "modified_random_walk": 1,
            "istar_sphere": 0}
    opts.update(options or {})
    radmc_io.write_radmc3d_inp(d / "radmc3d.inp", opts)
    written += ["dustopac.inp", "stars.inp", "wavelength_micron.inp", "radmc3d.inp"]
    return written
