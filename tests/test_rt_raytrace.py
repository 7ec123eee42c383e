"""Ray-traced images: RADMC-3D reference fluxes, the optically thin exact flux, the optically
thick limit, gradients, the star, and the FITS header."""

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgdisc import constants as const
from sgdisc import radmc_io as rio
from sgdisc.grid import SphericalGrid
from sgdisc.rt.opacity import interp_opacity, planck_nu
from sgdisc.rt.raytrace import image_header, make_camera, render_image
from sgdisc.rt.sources import Star

REF = pathlib.Path(__file__).parent / "data" / "radmc3d"
STAR = Star(2 * const.R_SUN, 4000.0)


@pytest.fixture(scope="module")
def silicate():
    return rio.read_dustkappa(REF / "dustkappa_silicate.inp")


def test_reference_image_fluxes(silicate):
    """RADMC-3D's temperatures on its own grid, 256^2 pixels over 880 au, i = 30 deg, 140 pc, star
    included: total flux 2.33e-5 Jy at 1300 um (no scattering) and 1.14e-3 Jy at 450 um within
    3 %, and the 1300 um image pixel by pixel (median 1 %; RADMC-3D's image.out, read x fastest,
    is our image transposed)."""
    g = rio.read_amr_grid(REF / "amr_grid.inp")
    rho = rio.read_dust_density(REF / "dust_density.inp", g)
    T = rio.read_dust_temperature(REF / "dust_temperature.dat", g)
    im_ref = rio.read_image(REF / "image_1300_t1noscat.out.gz")
    ref_1300 = rio.image_to_jy_per_pixel(im_ref, 140 * const.PC)[0]
    f_ref_450 = rio.image_to_jy_per_pixel(rio.read_image(REF / "image_450_t1.out.gz"), 140 * const.PC).sum()
    pix_as = im_ref["pixsize_x_cm"] / (140 * const.PC) / const.ARCSEC
    cam = make_camera(g, 256, pix_as, 140.0, incl_deg=30.0)
    assert cam.n_overflow == 0
    img = np.asarray(render_image(cam, rho, T, silicate, lam_um=[1300.0, 450.0], star=STAR))
    assert img[0].sum() == pytest.approx(ref_1300.sum(), rel=0.03)
    assert img[1].sum() == pytest.approx(f_ref_450, rel=0.03)
    m = ref_1300 > 1e-3 * ref_1300.max()
    assert np.median(np.abs(img[0].T - ref_1300)[m] / ref_1300[m]) < 0.01
    # without sub-pixeling RADMC-3D loses 19 % at 1300 um; so do we, roughly
    cam0 = make_camera(g, 256, pix_as, 140.0, incl_deg=30.0, max_level=0)
    f0 = float(np.asarray(render_image(cam0, rho, T, silicate, lam_um=[1300.0], star=STAR)).sum())
    assert 0.05 < 1 - f0 / ref_1300.sum() < 0.35


@pytest.fixture(scope="module")
def thin_model():
    g = SphericalGrid(np.geomspace(1 * const.AU, 100 * const.AU, 31), np.linspace(0, np.pi / 2, 9),
                      np.linspace(0, 2 * np.pi, 5), mirror=True)
    rc, tc = g.r_centres, g.theta_centres
    rho = (1e-20 * (rc / const.AU) ** -1)[None, :, None, None] * np.exp(-((tc - np.pi / 2) / 0.3) ** 2)[None, None, :, None]
    rho = rho * np.ones((1,) + g.shape)
    rho[0, :, :, 1] *= 2.0  # not axisymmetric
    T = (200 * (rc / const.AU) ** -0.5)[None, :, None, None] * np.ones((1,) + g.shape)
    return g, rho, T


def test_optically_thin_exact_flux(thin_model, silicate):
    """tau << 1: F = sum kabs rho V 4 pi B(T) / (4 pi d^2) to 1e-3 (3D grid, mirrored, inclined, rotated)."""
    g, rho, T = thin_model
    d = 100.0
    lam = np.array([1300.0, 870.0])
    kap = interp_opacity(silicate["lam_um"], silicate["kabs"], lam)
    nu = const.C_LIGHT / (lam * 1e-4)
    f_exact = [np.sum(k * rho * g.volumes * g.hemisphere_factor * planck_nu(n, T)) / (d * const.PC) ** 2 / const.JY
               for k, n in zip(kap, nu)]
    pix = 2 * 100 * const.AU * 1.02 / 64 / (d * const.PC) / const.ARCSEC
    cam = make_camera(g, 64, pix, d, incl_deg=40.0, pa_deg=30.0, subpixel_fraction=1.0)
    img = np.asarray(render_image(cam, rho, T, silicate, lam_um=lam))
    np.testing.assert_allclose(img.sum(axis=(1, 2)), f_exact, rtol=1e-3)


def test_optically_thick_face_on_is_blackbody(silicate):
    """A face-on disc with huge optical depth at uniform T: I_nu = B_nu(T) in every pixel that
    sees it (Jy/pixel / pixel solid angle)."""
    g = SphericalGrid(np.geomspace(1 * const.AU, 50 * const.AU, 21), np.linspace(np.pi / 2 - 0.3, np.pi / 2, 6),
                      np.array([0, 2 * np.pi]), mirror=True)
    rho = np.full((1,) + g.shape, 1e-10)
    T = np.full((1,) + g.shape, 35.0)
    cam = make_camera(g, 32, 0.2, 10.0, incl_deg=0.0)  # 2 au pixels
    img = np.asarray(render_image(cam, rho, T, silicate, freq_ghz=[230.0]))[0]
    omega = (cam.pixel_cm / cam.distance_cm) ** 2
    I = img * const.JY / omega
    X = (np.arange(32) - 15.5) * cam.pixel_cm
    R = np.hypot(X[None, :], X[:, None])
    inside = (R > 3 * const.AU) & (R < 40 * const.AU)
    np.testing.assert_allclose(I[inside], planck_nu(230e9, 35.0), rtol=1e-6)


def test_gradients(thin_model, silicate):
    """d(flux)/d(density scale) and d(flux)/d(T scale) against central finite differences."""
    g, rho, T = thin_model
    pix = 2 * 100 * const.AU * 1.02 / 32 / (100 * const.PC) / const.ARCSEC
    cam = make_camera(g, 32, pix, 100.0, incl_deg=60.0)

    def flux(a, b):
        return jnp.sum(render_image(cam, a * rho * 1e6, b * T, silicate, lam_um=[1300.0]))

    ga, gb = jax.grad(flux, argnums=(0, 1))(1.0, 1.0)
    h = 1e-4
    fa = (flux(1 + h, 1.0) - flux(1 - h, 1.0)) / (2 * h)
    fb = (flux(1.0, 1 + h) - flux(1.0, 1 - h)) / (2 * h)
    assert float(ga) == pytest.approx(float(fa), rel=1e-5)
    assert float(gb) == pytest.approx(float(fb), rel=1e-5)
    assert np.isfinite(float(ga)) and float(ga) > 0


def test_star_and_header(silicate):
    """An empty grid shows the star only: F = pi R*^2 B(T*) / d^2 at the image centre, where the
    header's reference pixel is: (n-1)/2 (0-based), shared by the 4 central pixels for even n."""
    g = SphericalGrid(np.geomspace(1 * const.AU, 10 * const.AU, 5), np.linspace(0, np.pi / 2, 3),
                      np.array([0, 2 * np.pi]), mirror=True)
    z = np.zeros((1,) + g.shape)
    cam = make_camera(g, 16, 0.1, 100.0, incl_deg=45.0)
    img = np.asarray(render_image(cam, z, z + 10.0, silicate, freq_ghz=[345.0], star=STAR))[0]
    f = np.pi * (STAR.rstar_cm / (100 * const.PC)) ** 2 * planck_nu(345e9, 4000.0) / const.JY
    assert img.sum() == pytest.approx(f, rel=1e-12)
    np.testing.assert_allclose(img[7:9, 7:9], f / 4, rtol=1e-12)
    h = image_header(cam, [345.0])
    assert h["CDELT1"] == pytest.approx(-0.1 / 3600) and h["CRPIX1"] == 8.5 and h["BUNIT"] == "Jy/pixel"
    J, I = np.indices(img.shape)
    assert [(img * J).sum() / f + 1, (img * I).sum() / f + 1] == pytest.approx([h["CRPIX2"], h["CRPIX1"]], abs=1e-9)
    cam15 = make_camera(g, 15, 0.1, 100.0, incl_deg=45.0)  # odd n: one central pixel
    img15 = np.asarray(render_image(cam15, z, z + 10.0, silicate, freq_ghz=[345.0], star=STAR))[0]
    assert img15[7, 7] == pytest.approx(f, rel=1e-12) and image_header(cam15, [345.0])["CRPIX1"] == 8.0
    with pytest.raises(ValueError, match="pixel_arcsec"):
        make_camera(g, 16, -1.0, 100.0)
    with pytest.raises(ValueError, match="freq_ghz"):
        render_image(cam, z, z, silicate)
