"""RADMC-3D file readers/writers: the reference files and round trips."""

import json
import pathlib

import numpy as np
import pytest

from sgdisc import constants as const
from sgdisc import radmc_io as rio
from sgdisc.grid import SphericalGrid

REF = pathlib.Path(__file__).parent / "data" / "radmc3d"


@pytest.fixture(scope="module")
def params():
    return json.loads((REF / "setup_params.json").read_text())


@pytest.fixture(scope="module")
def grid():
    return rio.read_amr_grid(REF / "amr_grid.inp")


def test_reference_grid(grid, params):
    assert grid.shape == (params["nr"], params["ntheta"], params["nphi"])
    assert grid.mirror
    assert grid.r_walls[0] == pytest.approx(params["rin_grid"] * const.AU, rel=1e-9)
    assert grid.r_walls[-1] == pytest.approx(params["rout_grid"] * const.AU, rel=1e-9)
    assert grid.theta_walls[-1] == pytest.approx(np.pi / 2, abs=1e-14)
    # 32 uniform cells on [pi/2 - 0.35, pi/2]
    assert np.allclose(np.diff(grid.theta_walls[32:]), 0.35 / 32, rtol=1e-10)
    # log-uniform radii
    dlog = np.diff(np.log(grid.r_walls))
    assert np.allclose(dlog, dlog[0], rtol=1e-8)


def test_reference_density_mass_and_order(grid, params):
    rho = rio.read_dust_density(REF / "dust_density.inp", grid)
    assert rho.shape == (1, 100, 64, 1)
    # mass on the grid (both hemispheres) is exactly the stated dust mass; the setup used
    # M_sun = 1.98847e33 g (3e-5 above sgdisc's IAU value), hence rel=1e-4
    assert grid.mass(rho[0]) == pytest.approx(params["grid_dust_mass_msun"] * const.M_SUN, rel=1e-4)
    # transposition: the density must peak at the midplane (last theta cell) at every radius
    # inside the disc, and decrease outwards at the midplane (Sigma ~ R^-1.5, H ~ R^1.125)
    assert np.all(np.argmax(rho[0, :, :, 0], axis=1) == 63)
    assert np.all(np.diff(rho[0, :, 63, 0]) < 0)
    # midplane radial optical depth at 0.81 um from the opacity file vs setup_params
    tau = params["kext_0p81um"] * np.sum(rho[0, :, 63, 0] * np.diff(grid.r_walls))
    assert tau == pytest.approx(params["tau_midplane_0p81um_grid"], rel=1e-4)


def test_reference_temperature(grid):
    T = rio.read_dust_temperature(REF / "dust_temperature.dat", grid)
    assert T.shape == (1, 100, 64, 1)
    assert np.all(np.isfinite(T)) and np.all(T > 0)
    # README: midplane 91.4 K at 1 au (mean of two seeds); nearest cell centre
    TB = rio.read_dust_temperature(REF / "dust_temperature_seedB.dat", grid)
    Tm = 0.5 * (T + TB)[0, :, 63, 0]
    logr = np.log(grid.r_centres / const.AU)
    for r_au, t_ref in ((1.0, 91.4), (10.0, 48.0), (100.0, 24.9)):
        t = np.interp(np.log(r_au), logr, Tm)
        assert t == pytest.approx(t_ref, rel=0.03)


def test_reference_opacity_and_star(params):
    k = rio.read_dustkappa(REF / "dustkappa_silicate.inp")
    assert k["lam_um"].size == 1000
    assert np.interp(np.log(1300.0), np.log(k["lam_um"]), k["kabs"]) == pytest.approx(0.119, rel=0.02)
    assert np.interp(np.log(450.0), np.log(k["lam_um"]), k["kabs"]) == pytest.approx(1.00, rel=0.02)
    assert rio.read_dustopac(REF / "dustopac.inp") == ["silicate"]
    s = rio.read_stars(REF / "stars.inp")
    assert s["teff_k"][0] == 4000.0
    assert s["rstar_cm"][0] == pytest.approx(2 * const.R_SUN, rel=2e-3)
    lam = rio.read_wavelength_micron(REF / "wavelength_micron.inp")
    assert lam.size == 100 and lam[0] == pytest.approx(0.1) and lam[-1] == pytest.approx(1e4)
    opts = rio.read_radmc3d_inp(REF / "radmc3d.inp")
    assert opts["nphot"] == 10_000_000 and opts["scattering_mode_max"] == 1


def test_reference_image_flux():
    im = rio.read_image(REF / "image_1300_t1noscat.out.gz")
    assert im["intensity"].shape == (1, 256, 256)
    assert im["lam_um"][0] == pytest.approx(1300.0)
    # README: 880 au over 256 pixels
    assert im["pixsize_x_cm"] * 256 / const.AU == pytest.approx(880.0, rel=1e-3)
    f = rio.image_to_jy_per_pixel(im, 140 * const.PC).sum()
    assert f == pytest.approx(2.33e-5, rel=5e-3)
    # the star sits at the centre: brightest pixel at (127/128, 127/128)
    iy, ix = np.unravel_index(np.argmax(im["intensity"][0]), (256, 256))
    assert 127 <= iy <= 128 and 127 <= ix <= 128


def test_round_trips(tmp_path):
    rng = np.random.default_rng(1)
    g = SphericalGrid(np.geomspace(1e13, 1e15, 6), np.linspace(0.2, np.pi / 2, 5),
                      np.linspace(0, 2 * np.pi, 4), mirror=True)
    rio.write_amr_grid(tmp_path / "amr_grid.inp", g)
    g2 = rio.read_amr_grid(tmp_path / "amr_grid.inp")
    assert g2.mirror and g2.shape == g.shape
    np.testing.assert_array_equal(g2.r_walls, g.r_walls)
    np.testing.assert_array_equal(g2.theta_walls, g.theta_walls)
    np.testing.assert_array_equal(g2.phi_walls, g.phi_walls)

    rho = rng.random((2,) + g.shape) * 1e-15
    rio.write_dust_density(tmp_path / "dust_density.inp", rho)
    np.testing.assert_array_equal(rio.read_dust_density(tmp_path / "dust_density.inp", g), rho)
    # the file lists r fastest
    raw = np.loadtxt(tmp_path / "dust_density.inp", skiprows=3)
    assert raw[0] == rho[0, 0, 0, 0] and raw[1] == rho[0, 1, 0, 0] and raw[5] == rho[0, 0, 1, 0]
    T = 10 + 100 * rng.random((1,) + g.shape)
    rio.write_dust_temperature(tmp_path / "dust_temperature.dat", T)
    np.testing.assert_array_equal(rio.read_dust_temperature(tmp_path / "dust_temperature.dat", g), T)

    lam = np.geomspace(0.1, 1e4, 20)
    kabs, ksca, gg = 1e3 / lam, 5e2 / lam**2, np.full(20, 0.3)
    rio.write_dustkappa(tmp_path / "dustkappa_x.inp", lam, kabs, ksca, gg, header="test")
    k = rio.read_dustkappa(tmp_path / "dustkappa_x.inp")
    for a, b in ((k["lam_um"], lam), (k["kabs"], kabs), (k["ksca"], ksca), (k["g"], gg)):
        np.testing.assert_allclose(a, b, rtol=1e-8)
    rio.write_dustkappa(tmp_path / "dustkappa_y.inp", lam, kabs)
    assert np.all(rio.read_dustkappa(tmp_path / "dustkappa_y.inp")["ksca"] == 0)
    rio.write_dustopac(tmp_path / "dustopac.inp", ["x", "y"])
    assert rio.read_dustopac(tmp_path / "dustopac.inp") == ["x", "y"]

    rio.write_stars(tmp_path / "stars.inp", 1.4e11, 2e33, lam, 4350.0)
    s = rio.read_stars(tmp_path / "stars.inp")
    assert s["teff_k"][0] == 4350.0 and s["rstar_cm"][0] == 1.4e11 and s["mstar_g"][0] == 2e33
    np.testing.assert_allclose(s["lam_um"], lam, rtol=1e-8)
    rio.write_wavelength_micron(tmp_path / "wavelength_micron.inp", lam)
    np.testing.assert_allclose(rio.read_wavelength_micron(tmp_path / "wavelength_micron.inp"), lam, rtol=1e-8)
    rio.write_radmc3d_inp(tmp_path / "radmc3d.inp", {"nphot": 1e6, "scattering_mode_max": 1, "istar_sphere": False})
    assert rio.read_radmc3d_inp(tmp_path / "radmc3d.inp") == {"nphot": 1000000, "scattering_mode_max": 1, "istar_sphere": 0}

    img = rng.random((2, 3, 4))
    rio.write_image(tmp_path / "image.out", img, 1e13, 1e13, [1300.0, 450.0])
    im = rio.read_image(tmp_path / "image.out")
    np.testing.assert_array_equal(im["intensity"], img)
    assert im["nx"] == 4 and im["ny"] == 3


def test_errors(tmp_path):
    g = SphericalGrid(np.geomspace(1e13, 1e15, 3), np.linspace(0.2, np.pi / 2, 3), np.array([0, 2 * np.pi]), mirror=True)
    rio.write_dust_density(tmp_path / "d.inp", np.ones((1, 2, 2, 1)))
    g_bad = SphericalGrid(np.geomspace(1e13, 1e15, 4), np.linspace(0.2, np.pi / 2, 3), np.array([0, 2 * np.pi]))
    with pytest.raises(ValueError, match="cells"):
        rio.read_dust_density(tmp_path / "d.inp", g_bad)
    with pytest.raises(ValueError, match="rho"):
        rio.write_dust_density(tmp_path / "e.inp", np.ones((2, 2)))
    assert rio.read_dust_density(tmp_path / "d.inp", g).shape == (1, 2, 2, 1)


# ----------------------------------------------------------------------- binary formats
def test_binary_cell_field_layout_and_round_trip(tmp_path):
    """RADMC-3D 2.0 manual, "Binary I/O files": int64 iformat=1, int64 precision, int64 nrcells,
    int64 nrspec, then the values (r fastest, species slowest); data from byte 33."""
    rng = np.random.default_rng(2)
    g = SphericalGrid(np.geomspace(1e13, 1e15, 6), np.linspace(0.2, np.pi / 2, 5),
                      np.linspace(0, 2 * np.pi, 4), mirror=True)
    rho = rng.random((2,) + g.shape) * 1e-15
    p = tmp_path / "dust_density.binp"
    rio.write_dust_density(p, rho)
    raw = p.read_bytes()
    assert len(raw) == 32 + 8 * rho.size
    np.testing.assert_array_equal(np.frombuffer(raw[:32], "<i8"), [1, 8, g.n_cells, 2])
    vals = np.frombuffer(raw[32:], "<f8")
    assert vals[0] == rho[0, 0, 0, 0] and vals[1] == rho[0, 1, 0, 0] and vals[5] == rho[0, 0, 1, 0]
    assert vals[g.n_cells] == rho[1, 0, 0, 0]
    np.testing.assert_array_equal(rio.read_dust_density(p, g), rho)
    # single precision: 4-byte values, read back as the float32-rounded numbers
    p4 = tmp_path / "dust_temperature.bdat"
    T = 10 + 100 * rng.random((1,) + g.shape)
    rio.write_dust_temperature(p4, T, precision=4)
    raw4 = p4.read_bytes()
    assert len(raw4) == 32 + 4 * T.size and np.frombuffer(raw4[8:16], "<i8")[0] == 4
    np.testing.assert_array_equal(rio.read_dust_temperature(p4, g), T.astype(np.float32).astype(np.float64))


def test_binary_equals_ascii_reference_files(tmp_path, grid):
    """The RADMC-3D reference density and temperature, ASCII -> binary -> read: identical arrays."""
    for name, ext, rd, wr in (("dust_density.inp", ".binp", rio.read_dust_density, rio.write_dust_density),
                              ("dust_temperature.dat", ".bdat", rio.read_dust_temperature, rio.write_dust_temperature)):
        a = rd(REF / name, grid)
        p = tmp_path / (name.split(".")[0] + ext)
        wr(p, a)
        np.testing.assert_array_equal(rd(p, grid), a)
        wr(tmp_path / ("s_" + p.name), a, precision=4)
        b = rd(tmp_path / ("s_" + p.name), grid)
        np.testing.assert_array_equal(b, a.astype(np.float32).astype(np.float64))  # float32 as stored
    im = rio.read_image(REF / "image_1300_t1noscat.out.gz")
    rio.write_image(tmp_path / "image.bout", im["intensity"], im["pixsize_x_cm"], im["pixsize_y_cm"], im["lam_um"])
    ib = rio.read_image(tmp_path / "image.bout")
    np.testing.assert_array_equal(ib["intensity"], im["intensity"])
    assert ib["pixsize_x_cm"] == im["pixsize_x_cm"] and ib["lam_um"][0] == im["lam_um"][0]


def test_binary_image_layouts(tmp_path):
    """image.bout as radmc3dPy reads it (4 int64, pixel sizes, wavelengths, float64 x fastest),
    and the variant with a precision integer after iformat."""
    rng = np.random.default_rng(4)
    img = rng.random((2, 3, 5))
    p = tmp_path / "image.bout"
    rio.write_image(p, img, 2e13, 3e13, [1300.0, 870.0])
    raw = p.read_bytes()
    np.testing.assert_array_equal(np.frombuffer(raw[:32], "<i8"), [1, 5, 3, 2])
    np.testing.assert_array_equal(np.frombuffer(raw[32:64], "<f8"), [2e13, 3e13, 1300.0, 870.0])
    assert np.frombuffer(raw[64:72], "<f8")[0] == img[0, 0, 0] and np.frombuffer(raw[72:80], "<f8")[0] == img[0, 0, 1]
    im = rio.read_image(p)
    assert (im["nx"], im["ny"], im["nlam"]) == (5, 3, 2)
    np.testing.assert_array_equal(im["intensity"], img)
    q = tmp_path / "image_prec.bout"
    with open(q, "wb") as fh:
        np.array([1, 4, 5, 3, 2], "<i8").tofile(fh)
        np.array([2e13, 3e13, 1300.0, 870.0], "<f8").tofile(fh)
        img.astype("<f4").tofile(fh)
    np.testing.assert_array_equal(rio.read_image(q)["intensity"], img.astype(np.float32))


def test_binary_errors(tmp_path):
    g = SphericalGrid(np.geomspace(1e13, 1e15, 3), np.linspace(0.2, np.pi / 2, 3), np.array([0, 2 * np.pi]), mirror=True)
    with pytest.raises(ValueError, match="precision"):
        rio.write_dust_density(tmp_path / "d.binp", np.ones((1, 2, 2, 1)), precision=2)
    rio.write_dust_density(tmp_path / "d.binp", np.ones((1, 2, 2, 1)))
    (tmp_path / "t.binp").write_bytes((tmp_path / "d.binp").read_bytes()[:-8])
    with pytest.raises(ValueError, match="expected 4 values"):
        rio.read_dust_density(tmp_path / "t.binp", g)
    rio.write_image(tmp_path / "i.bout", np.ones((1, 2, 2)), 1e13, 1e13, [1300.0])
    (tmp_path / "j.bout").write_bytes((tmp_path / "i.bout").read_bytes()[:-4])
    with pytest.raises(ValueError, match="layout"):
        rio.read_image(tmp_path / "j.bout")
