"""Ray-traced continuum images on the spherical grid (formal solution, sub-pixel refinement).

Formal solution along each ray, marching from the far side towards the observer through cells of
constant source function S and extinction alpha:
    I <- I exp(-dtau) + S (1 - exp(-dtau)),   dtau = alpha l,
which is exact for piecewise-constant S and alpha. Absorption only by default
(alpha = sum_s rho_s kabs_s, S = B_nu(T_s) weighted by rho_s kabs_s); ``scattering="extinction"``
adds (1 - g) ksca to alpha and keeps only thermal emission as source (scattered light dropped,
an upper bound on the scattering dimming). At ALMA wavelengths the albedo of small grains is
< 0.1 and both agree to a few per cent.

Geometry is computed once per camera (which cells each ray crosses and for how long; no
dependence on density or temperature), so images are pure jnp functions of rho and T: they
are differentiable with ``jax.grad`` with respect to both.

Sub-pixel refinement (flux conserving): a square is split in four while it is larger than
``subpixel_fraction`` times the smallest cell it can meet; a ray through a square of impact
parameter >= b only meets cells with r >= b, so the criterion uses the smallest radial/polar
cell size outside b (``cell_size="radial"``: Delta r only, ``"all"``: also r Delta theta).

Image conventions (see docs/rt.md): array (n_freq, ny, nx); column index increases to the west
(RA decreasing, CDELT1 < 0), row index to the north; the star is at the image centre. The disc
(model x axis = line of nodes) lies along position angle PA (east of north); inclination i is
the angle between the model +z axis and the line of sight (i = 0: face-on, seen from +z).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from .. import constants as const
from ..grid import SphericalGrid
from . import geometry as geo
from .opacity import planck_nu, interp_opacity
from .sources import Star

__all__ = ["Camera", "make_camera", "render_image", "image_header"]


@dataclasses.dataclass(frozen=True, eq=False)
class Camera:
    """Rays of an image and their cell segments (numpy, density independent)."""

    nx: int
    ny: int
    pixel_cm: float
    distance_cm: float
    incl_deg: float
    pa_deg: float
    ray_pixel: np.ndarray  # (n_rays,) flat pixel index
    ray_weight: np.ndarray  # (n_rays,) sub-pixel area / pixel area
    seg_cell: np.ndarray  # (n_rays, n_seg) stored flat cell index (n_cells = empty)
    seg_len: np.ndarray  # (n_rays, n_seg) [cm]
    star_cell: np.ndarray  # (n_seg,) segments from the star to the observer
    star_len: np.ndarray
    star_pixel: np.ndarray  # (4,) flat indices of the pixels around the image centre
    star_weight: np.ndarray  # (4,) bilinear shares of the star's flux (1/4 each for even n)
    n_overflow: int  # rays that needed more than n_seg segments (should be 0)

    @property
    def n_rays(self) -> int:
        return int(self.ray_pixel.size)

    @property
    def pixel_arcsec(self) -> float:
        return self.pixel_cm / self.distance_cm / const.ARCSEC


def _cell_size_outside(grid: SphericalGrid, which: str):
    """h(b): smallest cell extent among shells reaching beyond impact parameter b."""
    rw = grid.r_walls
    dr = np.diff(rw)
    size = dr.copy()
    if which == "all":
        dth = np.min(np.diff(grid.theta_walls))
        size = np.minimum(size, rw[:-1] * dth)
    elif which != "radial":
        raise ValueError("cell_size must be 'radial' or 'all'")
    suffix = np.minimum.accumulate(size[::-1])[::-1]  # min over shells i..end

    def h(b):
        i = np.clip(np.searchsorted(rw, b, side="right") - 1, 0, size.size - 1)
        return suffix[i]

    return h


def _subpixels(nx, ny, pix, h, frac, max_level):
    """Quadtree sub-pixels: centres (X, Y) [cm], pixel index, area weight."""
    iy, ix = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    X = (ix.ravel() - (nx - 1) / 2.0) * pix
    Y = (iy.ravel() - (ny - 1) / 2.0) * pix
    P = (iy.ravel() * nx + ix.ravel())
    S = np.full(X.size, pix)
    out_x, out_y, out_p, out_w = [], [], [], []
    for level in range(max_level + 1):
        # distance from the origin to the square
        dx = np.maximum(np.abs(X) - S / 2, 0.0)
        dy = np.maximum(np.abs(Y) - S / 2, 0.0)
        bmin = np.hypot(dx, dy)
        split = (S > frac * h(bmin)) & (level < max_level)
        keep = ~split
        out_x.append(X[keep]); out_y.append(Y[keep]); out_p.append(P[keep]); out_w.append((S[keep] / pix) ** 2)
        if not np.any(split):
            break
        Xs, Ys, Ps, Ss = X[split], Y[split], P[split], S[split] / 2
        X = np.concatenate([Xs - Ss / 2, Xs + Ss / 2, Xs - Ss / 2, Xs + Ss / 2])
        Y = np.concatenate([Ys - Ss / 2, Ys - Ss / 2, Ys + Ss / 2, Ys + Ss / 2])
        P = np.tile(Ps, 4)
        S = np.tile(Ss, 4)
    return (np.concatenate(out_x), np.concatenate(out_y), np.concatenate(out_p), np.concatenate(out_w))


def _camera_basis(incl_deg, pa_deg):
    i = np.deg2rad(incl_deg)
    n = np.array([0.0, -np.sin(i), np.cos(i)])  # towards the observer
    e_r = np.array([1.0, 0.0, 0.0])
    e_v = np.array([0.0, np.cos(i), np.sin(i)])  # e_r x e_v = n
    pa = np.deg2rad(pa_deg)
    m = np.array([-np.sin(pa), np.cos(pa)])  # major axis in image (X right = west, Y up = north)
    mp = np.array([-np.cos(pa), -np.sin(pa)])
    return n, e_r, e_v, m, mp


@functools.partial(jax.jit, static_argnames=("n_seg",))
def _trace_segments(g: geo.RTGrid, x0, n, n_seg: int):
    """Cells and path lengths along straight rays x0 + t n (all lanes), up to n_seg segments."""
    L = x0.shape[0]
    r_out = g.r_aug[-1]
    r_min = g.r_aug[1]

    def body(st):
        k, x, alive, cells, lens = st
        ir, it, ip = geo.cell_index(g, x)
        c = geo.flat_index(g, ir, it, ip)
        s = geo.distance_to_cell_wall(g, x, n, ir, it, ip)
        s = jnp.where(alive, s, 0.0)
        cells = cells.at[:, k].set(jnp.where(alive, c, g.n_cells))
        lens = lens.at[:, k].set(s)
        r = jnp.sqrt(jnp.sum(x * x, -1))
        x = x + (s + geo.NUDGE * jnp.maximum(r, r_min))[:, None] * n
        rn = jnp.sqrt(jnp.sum(x * x, -1))
        alive = alive & (rn < r_out)
        return k + 1, x, alive, cells, lens

    def cond(st):
        return (st[0] < n_seg) & jnp.any(st[2])

    cells = jnp.full((L, n_seg), g.n_cells, jnp.int32)
    lens = jnp.zeros((L, n_seg))
    r0 = jnp.sqrt(jnp.sum(x0 * x0, -1))
    st = (0, x0, r0 < r_out, cells, lens)
    k, x, alive, cells, lens = jax.lax.while_loop(cond, body, st)
    return cells, lens, alive


def make_camera(grid: SphericalGrid, npix: int | tuple[int, int], pixel_arcsec: float, distance_pc: float,
                incl_deg: float = 0.0, pa_deg: float = 0.0, *, subpixel_fraction: float = 1.0,
                max_level: int = 10, cell_size: str = "radial", chunk: int = 8192) -> Camera:
    """Rays and segments for an image of npix (nx, ny) pixels of pixel_arcsec at distance_pc."""
    nx, ny = (npix, npix) if np.isscalar(npix) else npix
    if nx < 1 or ny < 1:
        raise ValueError("npix must be >= 1")
    if not pixel_arcsec > 0:
        raise ValueError("pixel_arcsec must be positive")
    if not distance_pc > 0:
        raise ValueError("distance_pc must be positive")
    if subpixel_fraction <= 0:
        raise ValueError("subpixel_fraction must be positive")
    d = distance_pc * const.PC
    pix = pixel_arcsec * const.ARCSEC * d
    h = _cell_size_outside(grid, cell_size)
    X, Y, P, W = _subpixels(nx, ny, pix, h, subpixel_fraction, max_level)
    n, e_r, e_v, m, mp = _camera_basis(incl_deg, pa_deg)
    u = X * m[0] + Y * m[1]
    v = X * mp[0] + Y * mp[1]
    p = u[:, None] * e_r[None, :] + v[:, None] * e_v[None, :]
    R = grid.r_walls[-1]
    b2 = u * u + v * v
    hit = b2 < R * R
    p, P, W, b2 = p[hit], P[hit], W[hit], b2[hit]
    t0 = -np.sqrt(R * R - b2) * (1 - 1e-12)
    x0 = p + t0[:, None] * n[None, :]
    g = geo.make_rt_grid(grid)
    n_seg = 2 * (g.n_r + 2) + 4 * (g.n_ta + 1) + 2 * (g.n_p + 1) + 8
    cells, lens, over = [], [], 0
    nj = jnp.asarray(n)
    for i0 in range(0, x0.shape[0], chunk):
        xs = x0[i0:i0 + chunk]
        pad = chunk - xs.shape[0]
        xs = np.concatenate([xs, np.full((pad, 3), 2 * R)]) if pad else xs
        c, l, alive = _trace_segments(g, jnp.asarray(xs), jnp.broadcast_to(nj, xs.shape), n_seg)
        c, l, alive = np.asarray(c), np.asarray(l), np.asarray(alive)
        keep = slice(0, chunk - pad)
        cells.append(c[keep]); lens.append(l[keep]); over += int(alive[keep].sum())
    # trim trailing all-empty columns
    cells = np.concatenate(cells) if cells else np.zeros((0, n_seg), np.int32)
    lens = np.concatenate(lens) if lens else np.zeros((0, n_seg))
    used = np.nonzero(np.any(lens > 0, axis=0))[0]
    last = int(used[-1]) + 1 if used.size else 1
    cells, lens = cells[:, :last], lens[:, :last]
    # star: from just outside the origin towards the observer
    xs = (0.5 * grid.r_walls[0] * n)[None, :]
    sc, sl, _ = _trace_segments(g, jnp.asarray(xs), nj[None, :], n_seg)
    # the star sits where the rays put the origin, 0-based ((nx-1)/2, (ny-1)/2) (a pixel corner for
    # even n, FITS CRPIX = (n+1)/2): its flux is shared bilinearly between the nearest pixels
    sx, sy = (nx - 1) / 2.0, (ny - 1) / 2.0
    x0, y0 = int(np.floor(sx)), int(np.floor(sy))
    fx, fy = sx - x0, sy - y0
    star_pix, star_w = [], []
    for ddx, ddy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        star_pix.append(min(y0 + ddy, ny - 1) * nx + min(x0 + ddx, nx - 1))
        star_w.append(wgt)
    return Camera(nx=nx, ny=ny, pixel_cm=pix, distance_cm=d, incl_deg=incl_deg, pa_deg=pa_deg,
                  ray_pixel=P.astype(np.int64), ray_weight=W, seg_cell=cells.astype(np.int32), seg_len=lens,
                  star_cell=np.asarray(sc[0]), star_len=np.asarray(sl[0]), star_pixel=np.asarray(star_pix, np.int64),
                  star_weight=np.asarray(star_w), n_overflow=over)


@jax.jit
def _formal_solution(alpha, source, cells, lens):
    """I = sum_k S_k (1 - e^-tau_k) exp(-sum_{j>k} tau_j) for segments ordered far -> near.

    alpha, source: (n_f, n_cells + 1); cells, lens: (n_rays, n_seg). Returns (n_f, n_rays).
    """
    tau = alpha[:, cells] * lens[None]  # (n_f, n_rays, n_seg)
    after = jnp.cumsum(tau[..., ::-1], axis=-1)[..., ::-1] - tau  # optical depth between segment and observer
    contrib = source[:, cells] * (-jnp.expm1(-tau)) * jnp.exp(-after)
    return jnp.sum(contrib, axis=-1)


def _cell_emission(rho, T, kabs, ksca, g, nu, scattering):
    """alpha (n_f, n_cells+1) and source (n_f, n_cells+1) from rho, T (n_s, n_cells) (jnp)."""
    a_abs = jnp.einsum("sf,sc->sfc", kabs, rho)  # (n_s, n_f, C)
    B = planck_nu(nu[None, :, None], T[:, None, :])  # (n_s, n_f, C)
    emis = jnp.sum(a_abs * B, axis=0)
    alpha = jnp.sum(a_abs, axis=0)
    if scattering == "extinction":
        alpha = alpha + jnp.einsum("sf,sc->fc", ksca * (1 - g), rho)
    S = jnp.where(alpha > 0, emis / jnp.where(alpha > 0, alpha, 1.0), 0.0)
    pad = jnp.zeros((alpha.shape[0], 1))
    return jnp.concatenate([alpha, pad], 1), jnp.concatenate([S, pad], 1)


def render_image(camera: Camera, rho, temperature, opacities, freq_ghz=None, *, lam_um=None,
                 star: Star | None = None, scattering: str = "absorption", chunk: int = 4096):
    """Image in Jy/pixel, shape (n_freq, ny, nx), for density rho and dust temperature T.

    rho, temperature: (n_species, n_r, n_theta, n_phi) [g cm^-3, K] (jnp or numpy;
    differentiable); opacities: dict or list of dicts (lam_um, kabs, ksca, g) [cm^2/g];
    freq_ghz or lam_um: the image frequencies; star: added as a point source at the image
    centre ((n-1)/2, shared between the four central pixels for even n), attenuated by exp(-tau)
    along its line of sight.
    """
    if (freq_ghz is None) == (lam_um is None):
        raise ValueError("give exactly one of freq_ghz or lam_um")
    if scattering not in ("absorption", "extinction"):
        raise ValueError("scattering must be 'absorption' or 'extinction'")
    if freq_ghz is not None:
        nu = np.atleast_1d(np.asarray(freq_ghz, dtype=np.float64)) * 1e9
        lam = const.C_LIGHT / nu * 1e4
    else:
        lam = np.atleast_1d(np.asarray(lam_um, dtype=np.float64))
        nu = const.C_LIGHT / (lam * 1e-4)
    if isinstance(opacities, dict):
        opacities = [opacities]
    kabs = np.stack([interp_opacity(o["lam_um"], o["kabs"], lam) for o in opacities])
    ksca = np.stack([interp_opacity(o["lam_um"], o.get("ksca", np.zeros_like(o["kabs"])), lam) for o in opacities])
    gg = np.stack([np.interp(np.log(lam), np.log(np.sort(o["lam_um"])),
                             np.asarray(o.get("g", np.zeros_like(o["kabs"])))[np.argsort(o["lam_um"])])
                   for o in opacities])
    rho = jnp.asarray(rho)
    T = jnp.asarray(temperature)
    if rho.ndim == 3:
        rho = rho[None]
    if T.ndim == 3:
        T = T[None]
    ns = rho.shape[0]
    if kabs.shape[0] != ns or T.shape[0] != ns:
        raise ValueError(f"rho, temperature and opacities must have the same number of species ({ns})")
    alpha, S = _cell_emission(rho.reshape(ns, -1), T.reshape(ns, -1), jnp.asarray(kabs), jnp.asarray(ksca),
                              jnp.asarray(gg), jnp.asarray(nu), scattering)
    n_f = nu.size
    npx = camera.nx * camera.ny
    img = jnp.zeros((n_f, npx))
    for i0 in range(0, camera.n_rays, chunk):
        sl = slice(i0, i0 + chunk)
        I = _formal_solution(alpha, S, jnp.asarray(camera.seg_cell[sl]), jnp.asarray(camera.seg_len[sl]))
        w = jnp.asarray(camera.ray_weight[sl])
        img = img.at[:, camera.ray_pixel[sl]].add(I * w[None, :])
    omega_pix = (camera.pixel_cm / camera.distance_cm) ** 2
    img = img * omega_pix / const.JY
    if star is not None:
        tau_s = jnp.sum(alpha[:, camera.star_cell] * camera.star_len[None, :], axis=1)
        f_star = np.pi * (star.rstar_cm / camera.distance_cm) ** 2 * planck_nu(nu, star.teff_k) / const.JY
        img = img.at[:, camera.star_pixel].add((f_star * jnp.exp(-tau_s))[:, None] * camera.star_weight[None, :])
    return img.reshape(n_f, camera.ny, camera.nx)


def image_header(camera: Camera, freq_ghz, ra_deg: float = 0.0, dec_deg: float = 0.0) -> dict:
    """FITS/WCS keywords for ``render_image`` output (units Jy/pixel; axes RA---SIN, DEC--SIN, FREQ)."""
    f = np.atleast_1d(np.asarray(freq_ghz, dtype=np.float64)) * 1e9
    pix_deg = camera.pixel_arcsec / 3600.0
    hdr = {
        "NAXIS": 3, "NAXIS1": camera.nx, "NAXIS2": camera.ny, "NAXIS3": f.size,
        "CTYPE1": "RA---SIN", "CUNIT1": "deg", "CDELT1": -pix_deg, "CRPIX1": (camera.nx + 1) / 2.0, "CRVAL1": ra_deg,
        "CTYPE2": "DEC--SIN", "CUNIT2": "deg", "CDELT2": pix_deg, "CRPIX2": (camera.ny + 1) / 2.0, "CRVAL2": dec_deg,
        "CTYPE3": "FREQ", "CUNIT3": "Hz", "CRPIX3": 1.0, "CRVAL3": float(f[0]),
        "CDELT3": float(f[1] - f[0]) if f.size > 1 else 1.0,
        "BUNIT": "Jy/pixel", "PIXSCALE": camera.pixel_arcsec, "DISTANCE": camera.distance_cm / const.PC,
        "INCL": camera.incl_deg, "PA": camera.pa_deg,
    }
    return hdr
