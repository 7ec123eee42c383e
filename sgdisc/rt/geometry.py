"""Ray/packet geometry on a spherical-polar grid (jit kernels shared by the Monte Carlo and the
ray tracer).

The stored grid (``sgdisc.grid.SphericalGrid``) is *augmented* for transport:
- r: a cavity cell [0, r_0] (index 0) is prepended; index n_r + 1 means "outside" (escaped);
- theta: a mirrored grid is unfolded to [theta_0, pi - theta_0] (the lower hemisphere maps to
  the same stored cells), and empty polar cells [0, theta_0], [theta_max, pi] are added where the
  grid does not reach the axis;
- phi: the stored walls (one cell with nphi = 1 means axisymmetric, no phi walls are crossed).
Each augmented cell maps to a stored flat index (C order of (n_r, n_theta, n_phi)) or to the
extra index ``n_cells`` that holds zero density ("empty").

Positions are in cm, the star at the origin. A packet's cell is always recomputed from its
position (after a nudge of 1e-9 r across the wall just hit), so no index bookkeeping can drift.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..grid import SphericalGrid

NUDGE = 1e-9  # relative step across a wall [fraction of r]
_BIG = 1e300


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RTGrid:
    """Augmented transport grid (see module docstring). Array fields are jnp float64/int32."""

    r_aug: jax.Array  # (n_r + 2,) radial walls with 0 prepended [cm]
    t_aug: jax.Array  # (n_ta + 1,) theta walls from 0 to pi [rad]
    cos_t: jax.Array  # cos of t_aug
    sin_t: jax.Array
    neg_cos_t: jax.Array  # -cos(t_aug), increasing: cells are found from mu = z / r (no atan2)
    p_walls: jax.Array  # (n_p + 1,) phi walls [rad]
    cell_map: jax.Array  # (n_r + 2, n_ta, n_p) int32 -> stored flat index, n_cells = empty
    t_mrw_lo: jax.Array  # (n_ta,) theta span of the physical cell (mirror cells merged)
    t_mrw_hi: jax.Array
    n_r: int = dataclasses.field(metadata=dict(static=True))
    n_ta: int = dataclasses.field(metadata=dict(static=True))
    n_p: int = dataclasses.field(metadata=dict(static=True))
    n_cells: int = dataclasses.field(metadata=dict(static=True))


def make_rt_grid(grid: SphericalGrid) -> RTGrid:
    """Build the augmented transport grid for ``grid`` (host-side, numpy)."""
    n_r, n_t, n_p = grid.shape
    tw = np.asarray(grid.theta_walls)
    if grid.mirror:
        full = np.concatenate([tw, np.pi - tw[::-1][1:]])
        stored = np.concatenate([np.arange(n_t), np.arange(n_t)[::-1]])
    else:
        full = tw.copy()
        stored = np.arange(n_t)
    lo = full[:-1].copy()
    hi = full[1:].copy()
    if grid.mirror:  # the midplane cell pair is one physical cell
        lo[n_t] = lo[n_t - 1]
        hi[n_t - 1] = hi[n_t]
    if full[0] > 1e-12:
        full = np.concatenate([[0.0], full])
        stored = np.concatenate([[-1], stored])
        lo = np.concatenate([[0.0], lo]); hi = np.concatenate([[full[1]], hi])
    else:
        full[0] = 0.0
    if full[-1] < np.pi - 1e-12:
        full = np.concatenate([full, [np.pi]])
        stored = np.concatenate([stored, [-1]])
        lo = np.concatenate([lo, [full[-2]]]); hi = np.concatenate([hi, [np.pi]])
    else:
        full[-1] = np.pi
    n_ta = full.size - 1
    pw = np.asarray(grid.phi_walls)
    if n_p > 1 and (abs(pw[0]) > 1e-10 or abs(pw[-1] - 2 * np.pi) > 1e-10):
        raise ValueError("grid.phi_walls: radiative transfer needs phi walls spanning [0, 2 pi] (or one phi cell)")
    n_cells = n_r * n_t * n_p
    cmap = np.full((n_r + 2, n_ta, n_p), n_cells, dtype=np.int32)
    ir = np.arange(n_r)[:, None, None]
    ip = np.arange(n_p)[None, None, :]
    for ja in range(n_ta):
        js = stored[ja]
        if js >= 0:
            cmap[1:n_r + 1, ja, :] = ((ir * n_t + js) * n_p + ip)[:, 0, :]
    r_aug = np.concatenate([[0.0], grid.r_walls])
    return RTGrid(
        r_aug=jnp.asarray(r_aug), t_aug=jnp.asarray(full), cos_t=jnp.asarray(np.cos(full)),
        sin_t=jnp.asarray(np.sin(full)), neg_cos_t=jnp.asarray(-np.cos(full)), p_walls=jnp.asarray(pw), cell_map=jnp.asarray(cmap),
        t_mrw_lo=jnp.asarray(lo), t_mrw_hi=jnp.asarray(hi),
        n_r=n_r, n_ta=n_ta, n_p=n_p, n_cells=n_cells,
    )


def cell_index(g: RTGrid, x):
    """Augmented indices (ir, it, ip) of position x (..., 3); ir = n_r + 1 outside the grid."""
    r = jnp.sqrt(jnp.sum(x * x, axis=-1))
    mu = x[..., 2] / jnp.where(r > 0, r, 1.0)
    ir = jnp.clip(jnp.searchsorted(g.r_aug, r, side="right") - 1, 0, g.n_r + 1)
    it = jnp.clip(jnp.searchsorted(g.neg_cos_t, -mu, side="right") - 1, 0, g.n_ta - 1)
    if g.n_p > 1:
        phi = jnp.mod(jnp.arctan2(x[..., 1], x[..., 0]), 2 * jnp.pi)
        ip = jnp.clip(jnp.searchsorted(g.p_walls, phi, side="right") - 1, 0, g.n_p - 1)
    else:
        ip = jnp.zeros_like(ir)
    return ir, it, ip


def flat_index(g: RTGrid, ir, it, ip):
    """Stored flat cell index (n_cells = empty or outside)."""
    return g.cell_map[jnp.clip(ir, 0, g.n_r + 1), it, ip]


def _sphere_out(r2, b, R):
    """Distance along u to the sphere |x| = R from inside (Eq.: s^2 + 2bs + r^2 - R^2 = 0)."""
    return -b + jnp.sqrt(jnp.maximum(b * b - r2 + R * R, 0.0))


def _sphere_in(r2, b, R):
    """Distance to the inner sphere |x| = R (> 0) from outside it, or BIG if missed."""
    disc = b * b - r2 + R * R
    hit = (b < 0) & (disc >= 0) & (R > 0)
    s = (r2 - R * R) / jnp.where(hit, -b + jnp.sqrt(jnp.maximum(disc, 0.0)), 1.0)
    return jnp.where(hit & (s > 0), s, _BIG)


def _cone(x, u, r2, b, cos_w, sin_w):
    """Smallest positive distance to the cone theta = theta_w (both roots, right sheet only)."""
    z, uz = x[..., 2], u[..., 2]
    c2 = cos_w * cos_w
    A = uz * uz - c2
    B = z * uz - c2 * b
    C = z * z - c2 * r2
    disc = B * B - A * C
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    q = -(B + jnp.where(B >= 0, sq, -sq))
    qs = jnp.where(q == 0, 1e-300, q)
    s1 = jnp.where(jnp.abs(A) > 1e-300, q / jnp.where(A == 0, 1.0, A), _BIG)
    s2 = C / qs

    def ok(s):
        zz = z + s * uz
        good = (s > 0) & (disc >= 0) & (zz * cos_w > 0)
        return jnp.where(good, s, _BIG)

    s_cone = jnp.minimum(ok(s1), ok(s2))
    # the equatorial plane (cos_w = 0): z + s uz = 0
    s_plane = jnp.where(uz * z < 0, -z / jnp.where(uz == 0, 1.0, uz), _BIG)
    s_plane = jnp.where(s_plane > 0, s_plane, _BIG)
    s = jnp.where(jnp.abs(cos_w) < 1e-14, s_plane, s_cone)
    return jnp.where(sin_w < 1e-12, _BIG, s)  # the axis is never a wall


def _phi_plane(x, u, phi_w):
    """Distance to the half-plane phi = phi_w."""
    nx, ny = -jnp.sin(phi_w), jnp.cos(phi_w)
    den = u[..., 0] * nx + u[..., 1] * ny
    s = -(x[..., 0] * nx + x[..., 1] * ny) / jnp.where(den == 0, 1e-300, den)
    px = x[..., 0] + s * u[..., 0]
    py = x[..., 1] + s * u[..., 1]
    good = (s > 0) & (px * jnp.cos(phi_w) + py * jnp.sin(phi_w) > 0)
    return jnp.where(good, s, _BIG)


def distance_to_cell_wall(g: RTGrid, x, u, ir, it, ip):
    """Distance along unit vector u from x to the first wall of cell (ir, it, ip) [cm]."""
    r2 = jnp.sum(x * x, axis=-1)
    b = jnp.sum(x * u, axis=-1)
    s = _sphere_out(r2, b, g.r_aug[jnp.minimum(ir + 1, g.n_r + 1)])
    s = jnp.minimum(s, _sphere_in(r2, b, g.r_aug[ir]))
    s = jnp.minimum(s, _cone(x, u, r2, b, g.cos_t[it], g.sin_t[it]))
    s = jnp.minimum(s, _cone(x, u, r2, b, g.cos_t[it + 1], g.sin_t[it + 1]))
    if g.n_p > 1:
        s = jnp.minimum(s, _phi_plane(x, u, g.p_walls[ip]))
        s = jnp.minimum(s, _phi_plane(x, u, g.p_walls[ip + 1]))
    return s


def distance_to_nearest_wall(g: RTGrid, x, ir, it, ip):
    """Shortest distance from x to any wall of its physical cell (for the modified random walk)."""
    r = jnp.sqrt(jnp.sum(x * x, axis=-1))
    rcyl = jnp.sqrt(x[..., 0] ** 2 + x[..., 1] ** 2)
    theta = jnp.arctan2(rcyl, x[..., 2])
    d = jnp.minimum(r - g.r_aug[ir], g.r_aug[jnp.minimum(ir + 1, g.n_r + 1)] - r)
    dtl = theta - g.t_mrw_lo[it]
    dth = g.t_mrw_hi[it] - theta
    d_t = r * jnp.sin(jnp.clip(jnp.minimum(dtl, dth), 0.0, jnp.pi / 2))
    d = jnp.minimum(d, d_t)
    if g.n_p > 1:
        phi = jnp.mod(jnp.arctan2(x[..., 1], x[..., 0]), 2 * jnp.pi)
        dp = jnp.minimum(phi - g.p_walls[ip], g.p_walls[ip + 1] - phi)
        d = jnp.minimum(d, rcyl * jnp.sin(jnp.clip(dp, 0.0, jnp.pi / 2)))
    return jnp.maximum(d, 0.0)


def isotropic_direction(u1, u2):
    """Unit vector uniform on the sphere from two uniforms in [0, 1)."""
    mu = 2.0 * u1 - 1.0
    phi = 2.0 * jnp.pi * u2
    s = jnp.sqrt(jnp.maximum(1.0 - mu * mu, 0.0))
    return jnp.stack([s * jnp.cos(phi), s * jnp.sin(phi), mu], axis=-1)


def hg_scatter(u, g_asym, u1, u2):
    """New direction after Henyey-Greenstein scattering with asymmetry g (Witt 1977 sampling)."""
    g_safe = jnp.where(jnp.abs(g_asym) < 1e-6, 0.0, g_asym)
    gg = jnp.where(g_safe == 0, 1.0, g_safe)
    t = (1.0 - gg * gg) / (1.0 - gg + 2.0 * gg * u1)
    mu_hg = (1.0 + gg * gg - t * t) / (2.0 * gg)
    mu = jnp.clip(jnp.where(g_safe == 0, 2.0 * u1 - 1.0, mu_hg), -1.0, 1.0)
    phi = 2.0 * jnp.pi * u2
    sin_t = jnp.sqrt(jnp.maximum(1.0 - mu * mu, 0.0))
    # orthonormal basis around u
    ux, uy, uz = u[..., 0], u[..., 1], u[..., 2]
    a = jnp.where(jnp.abs(uz)[..., None] < 0.9, jnp.array([0.0, 0.0, 1.0]), jnp.array([1.0, 0.0, 0.0]))
    e1 = jnp.cross(u, a)
    e1 = e1 / jnp.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = jnp.cross(u, e1)
    del ux, uy, uz
    return (mu[..., None] * u + (sin_t * jnp.cos(phi))[..., None] * e1
            + (sin_t * jnp.sin(phi))[..., None] * e2)
