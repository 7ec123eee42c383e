"""Differentiability: gradients through beam mode and the NUFFT visibilities."""

import numpy as np
import pytest
import jax
import jax.numpy as jnp

import sgdisc  # noqa: F401  (x64)
from sgdisc.observe import Beam, beam_area_pixels, convolve_beam
from sgdisc.observe import uv as uvm

ARCSEC = np.pi / 648000.0


def test_grad_beam_convolution_flux():
    # d(flux of the beam-convolved image)/d(pixel) = 1 for every pixel (flux conservation)
    beam = Beam(0.03, 0.025, 30.0)  # sigma ~ 2.5 pixels: >= 8 sigma from the crop edges below
    img = jnp.zeros((64, 64)).at[32, 32].set(1e-3)
    area = beam_area_pixels(beam, 0.005)
    g = jax.grad(lambda x: jnp.sum(convolve_beam(x, beam, 0.005)) / area)(img)
    inner = np.asarray(g)[20:44, 20:44]  # away from the edges (the output is cropped)
    assert np.allclose(inner, 1.0, atol=1e-6)


def test_grad_visibility_chi2_matches_finite_difference():
    rng = np.random.default_rng(5)
    n, px = 32, 0.02 * ARCSEC
    img = jnp.asarray(rng.normal(size=(n, n)) * 1e-3)
    u, v = rng.uniform(-1e6, 1e6, 200), rng.uniform(-1e6, 1e6, 200)
    data = uvm.visibilities_dft(img * 0.9, u, v, px)

    def chi2(x):
        r = uvm.visibilities_nufft(x, u, v, px, eps=1e-12) - data
        return jnp.sum(jnp.abs(r) ** 2)

    g = np.asarray(jax.grad(chi2)(img))
    h = 1e-7
    for j, i in [(3, 4), (16, 16), (30, 1)]:
        e = jnp.zeros((n, n)).at[j, i].set(h)
        fd = (chi2(img + e) - chi2(img - e)) / (2 * h)
        assert g[j, i] == pytest.approx(float(fd), rel=1e-5)
