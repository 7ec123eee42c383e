"""HDF5 round trip of a DiscModel and the RADMC-3D export's file layout (RADMC-3D 2.0 manual,
chapter "Input files": amr_grid.inp, dust_density.inp, dustopac.inp, dustkappa_*.inp,
stars.inp, wavelength_micron.inp, radmc3d.inp)."""


import h5py
import numpy as np
import pytest

from sgdisc import constants as const
from sgdisc import dust as D
from sgdisc import grid as G
from sgdisc import io as sio
from sgdisc import radmc_io
from sgdisc import structure as S
from sgdisc.disc import _PROFILE_FIELDS, _PROFILE_SCALARS

from test_structure import power_law_profile

AU = const.AU


@pytest.fixture(scope="module")
def model():
    prof = power_law_profile(n=48)
    grid = G.make_disc_grid(1 * AU, 80 * AU, n_r=10, n_theta=5, n_phi=8, psi_max=0.5, dpsi0=0.02)
    return S.build_disc_model(prof, grid, spiral=S.make_spiral_params(m=3),
                              dust=D.make_dust_params(n_dust=4, mode="trapping"))


def test_hdf5_round_trip_exact(model, tmp_path):
    path = tmp_path / "disc.h5"
    sio.write_model(model, path)
    back = sio.read_model(path)
    for w in ("r_walls", "theta_walls", "phi_walls"):
        np.testing.assert_array_equal(getattr(back.grid, w), getattr(model.grid, w))
    assert back.grid.mirror == model.grid.mirror
    np.testing.assert_array_equal(back.rho_gas, model.rho_gas)
    np.testing.assert_array_equal(back.rho_dust, model.rho_dust)
    np.testing.assert_array_equal(back.a_walls, model.a_walls)
    for f in _PROFILE_FIELDS + _PROFILE_SCALARS:
        a, b = np.asarray(getattr(back.profile, f)), np.asarray(getattr(model.profile, f))
        np.testing.assert_array_equal(a, b)
        assert a.dtype == b.dtype
    assert back.spiral == model.spiral
    assert back.dust == model.dust
    assert back.info == model.info
    with h5py.File(path) as f:
        assert f["gas/rho"].attrs["units"] == "g cm-3"
        assert f["grid/r_walls"].attrs["units"] == "cm"
        assert f["profile/sigma"].attrs["units"] == "g cm-2"
        assert f["profile/mdot"].attrs["units"] == "g s-1"
    with pytest.raises(ValueError, match="directory"):
        sio.write_model(model, tmp_path / "missing" / "x.h5")


def _numbers(path):
    out = []
    for line in open(path):
        line = line.split("#", 1)[0]
        out += line.split()
    return out


def test_radmc3d_export_layout(model, tmp_path):
    files = sio.export_radmc3d(model, tmp_path, teff=4000.0, rstar_rsun=2.0)
    for f in ("amr_grid.inp", "dust_density.inp", "dustopac.inp", "stars.inp",
              "wavelength_micron.inp", "radmc3d.inp"):
        assert (tmp_path / f).exists() and f in files
    g = model.grid
    n_r, n_t, n_p = g.shape
    # amr_grid.inp: iformat=1, grid style 0 (regular), coordsystem 100-199 (spherical), gridinfo,
    # incl_x incl_y incl_z, nx ny nz, then the nx+1, ny+1, nz+1 walls (r [cm], theta, phi [rad])
    tok = _numbers(tmp_path / "amr_grid.inp")
    assert [int(t) for t in tok[:4]] == [1, 0, 100, 0]
    assert [int(t) for t in tok[4:7]] == [1, 1, 1]
    assert [int(t) for t in tok[7:10]] == [n_r, n_t, n_p]
    walls = np.array(tok[10:], dtype=float)
    assert walls.size == n_r + n_t + n_p + 3
    np.testing.assert_allclose(walls[:n_r + 1], g.r_walls, rtol=1e-12)
    np.testing.assert_allclose(walls[n_r + 1:n_r + n_t + 2], g.theta_walls, rtol=1e-12)
    # dust_density.inp: iformat=1, n_cells, n_species, then rho with r fastest, then theta, phi
    tok = _numbers(tmp_path / "dust_density.inp")
    assert int(tok[0]) == 1 and int(tok[1]) == g.n_cells and int(tok[2]) == model.n_dust
    vals = np.array(tok[3:], dtype=float)
    assert vals.size == g.n_cells * model.n_dust
    ispec, ir, it, ip = 2, 3, 1, 5
    idx = ispec * g.n_cells + ir + n_r * (it + n_t * ip)
    assert vals[idx] == pytest.approx(model.rho_dust[ispec, ir, it, ip], rel=1e-15)
    # dustopac.inp: iformat 2, n_species, then per species: inputstyle 1, iquantum 0, name
    # (RADMC-3D reads the first item of each line; the rest is a comment)
    first = [ln.split()[0] for ln in open(tmp_path / "dustopac.inp") if ln.strip()]
    assert int(first[0]) == 2 and int(first[1]) == model.n_dust
    body = [t for t in first[2:] if not set(t) <= set("=-")]
    assert body == sum([["1", "0", f"sgdisc_a{i:02d}"] for i in range(model.n_dust)], [])
    names = [ln.split()[0] for ln in open(tmp_path / "dustopac.inp") if "Extension of name" in ln]
    assert len(names) == model.n_dust
    kabs, ksca, gg, lam = model.dust_opacities()
    for i, nm in enumerate(names):
        # dustkappa_<name>.inp: iformat 3, n_lam, then lambda [um], kabs, ksca, g
        tok = _numbers(tmp_path / f"dustkappa_{nm}.inp")
        assert int(tok[0]) == 3 and int(tok[1]) == lam.size
        tab = np.array(tok[2:], dtype=float).reshape(lam.size, 4)
        np.testing.assert_allclose(tab[:, 0], lam, rtol=1e-9)
        np.testing.assert_allclose(tab[:, 1], kabs[i], rtol=1e-9)
        np.testing.assert_allclose(tab[:, 3], gg[i], rtol=1e-9, atol=1e-12)
    # stars.inp: iformat 2, nstars nlam, then rstar mstar x y z, the wavelengths, -T_eff
    tok = _numbers(tmp_path / "stars.inp")
    assert int(tok[0]) == 2 and int(tok[1]) == 1 and int(tok[2]) == lam.size
    assert float(tok[3]) == pytest.approx(2.0 * const.R_SUN) and float(tok[4]) == pytest.approx(const.M_SUN)
    assert float(tok[-1]) == pytest.approx(-4000.0)
    # wavelength_micron.inp: n, then lambda
    tok = _numbers(tmp_path / "wavelength_micron.inp")
    assert int(tok[0]) == lam.size and np.allclose(np.array(tok[1:], float), lam)
    opts = radmc_io.read_radmc3d_inp(tmp_path / "radmc3d.inp")
    assert opts["nphot"] == 1_000_000 and opts["scattering_mode_max"] == 1
    # and the project's readers round-trip them
    g2 = radmc_io.read_amr_grid(tmp_path / "amr_grid.inp")
    np.testing.assert_allclose(g2.r_walls, g.r_walls, rtol=1e-12)
    assert g2.mirror == g.mirror
    rho = radmc_io.read_dust_density(tmp_path / "dust_density.inp", g2)
    np.testing.assert_allclose(rho, model.rho_dust, rtol=1e-15)
    assert radmc_io.read_dustopac(tmp_path / "dustopac.inp") == names
    # dust mass in the files = 0.01 x gas mass of the model (RADMC-3D's own mass is 2 sum rho V)
    assert float(np.sum(g2.mass(rho))) == pytest.approx(0.01 * model.info["mass_gas"], rel=1e-12)
