"""Diffusion fill-in for Monte Carlo temperatures in optically thick, poorly sampled cells.

Monte Carlo radiative equilibrium starves the midplane of a massive disc: at Sigma ~ 1e4 g cm^-2
hardly any packet reaches it, the absorbed-energy estimator is dominated by a few deposits, and
T ~ E^(1/4) is both noisy and biased low (a cell without a deposit sits at the table floor).
Following Min et al. (2009, A&A 497, 155, Sect. 3.3) and Pinte et al. (2009), cells that are
optically thick *and* poorly sampled are replaced by the solution of the radiative diffusion
equation,

    div F = q,   F = -D grad(u),   u = T^4,   D = 4 sigma / (3 chi_R(T)),

with chi_R the Rosseland-mean extinction (absorption + (1 - g) scattering) of the local dust mix
[cm^-1] and q the internal (accretion) heating per volume. It is discretised by finite volumes on
the spherical grid (face conductance A / (d_a/D_a + d_b/D_b)); well-sampled neighbours are
Dirichlet boundaries with their Monte Carlo u; a dust-free neighbour is a vacuum boundary with
the Eddington surface term (flux sigma u / (3 tau_a / 4 + 1/2)); the midplane of a mirrored grid
and the grid's own edges carry no flux. The linear system is symmetric positive definite and is
solved directly (scipy.sparse); chi_R(T) is updated by Picard iteration.

Which cells: relative MC error (``MCResult.t_error / T``, from independent sub-batches) above
``rel_max``, no deposit at all, or fewer than ``visits_min`` packet events; and Rosseland optical depth from the pole down to the cell
above ``tau_min``. Everything else keeps its Monte Carlo temperature, so optically thin cells
(where diffusion is wrong) are never touched. All species of a filled cell share its T (thermal
contact: at these optical depths the radiation field is a blackbody at T).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .. import constants as const

__all__ = ["DiffusionInfo", "rosseland_extinction", "diffusion_fill"]

REL_MAX = 0.1  # cells with a relative MC temperature error above this (or fewer packet events than
VISITS_MIN = 30  # this; a starved cell's own heating can make its estimate look precise) ...
TAU_MIN = 3.0  # ... that lie deeper than this Rosseland optical depth (from the pole) are filled
TAU_ALL = np.inf  # cells deeper than this (from the pole and from the inner edge) are filled whatever their
#                  statistics. tau_all = 3 cut the seed-to-seed 345 GHz flux scatter of a 1e5-packet mcrt-2d run
#                  of a 30 au disc from 3.9 % to 0.85 % (the sub-batch error misses rare long random walks;
#                  docs/rt.md); not yet the default: the ladder and auto-vs-max numbers were measured without it
N_PICARD = 6
PICARD_TOL = 1e-3  # relative change of T between Picard iterations (MC noise is ~1e-2)
DIRECT_MAX = 30_000  # unknowns up to which the system is factorised directly; above: preconditioned CG
CG_RTOL = 1e-9


def _solve(M, rhs, x0):
    """M u = rhs for the SPD diffusion matrix: sparse LU when small, else conjugate gradients with
    a Jacobi preconditioner started from the previous Picard iterate (falls back to LU)."""
    n = M.shape[0]
    if n <= DIRECT_MAX:
        return spla.spsolve(M, rhs)
    d = M.diagonal()
    s = 1.0 / np.sqrt(d)
    Ms = sp.diags(s) @ M @ sp.diags(s)  # symmetric Jacobi scaling: unit diagonal
    y0 = None if x0 is None else x0 / s
    y, status = spla.cg(Ms.tocsr(), rhs * s, x0=y0, rtol=CG_RTOL, maxiter=20_000)
    if status != 0:
        return spla.spsolve(M, rhs)
    return y * s


@dataclasses.dataclass(frozen=True)
class DiffusionInfo:
    """What the fill-in did: cells filled (mask over the grid), Picard iterations and the last
    relative change of T, luminosity balance of the filled region, wall time."""

    filled: np.ndarray  # bool (n_r, n_theta, n_phi)
    n_filled: int
    n_dust_cells: int
    iterations: int
    last_rel_change: float
    heat_in: float  # internal heating of the filled cells [erg/s, both hemispheres]
    flux_out: float  # net flux leaving the filled region through its boundary [erg/s, both hemispheres]
    wall_s: float

    @property
    def fraction(self) -> float:
        return self.n_filled / max(self.n_dust_cells, 1)


def _dbdt_weights(nu, dnu, T):
    """dB_nu/dT dnu normalised over the grid, for each T: (n_T, n_f)."""
    T = np.asarray(T, dtype=np.float64)[:, None]
    x = const.H_PLANCK * nu[None, :] / (const.K_B * T)
    with np.errstate(over="ignore", invalid="ignore"):
        em1 = np.expm1(np.minimum(x, 700.0))
        w = nu[None, :] ** 4 * np.exp(np.minimum(x, 700.0)) / em1 ** 2 * dnu[None, :]
    w = np.where(np.isfinite(w), w, 0.0)
    s = w.sum(1, keepdims=True)
    return w / np.where(s > 0, s, 1.0)


def rosseland_extinction(tables, rho_cells, T, chunk: int = 65536):
    """Rosseland-mean extinction chi_R [cm^-1] of the local dust mix.

    1/chi_R = sum_nu w_nu(T) / chi_nu, chi_nu = sum_s rho_s (kabs_s + (1 - g_s) ksca_s), w the
    normalised dB/dT dnu at T (log-linear between the tables' temperature rows).
    tables: ``opacity.DustTables``; rho_cells (n_s, N) [g cm^-3]; T (N,) [K]."""
    nu = np.asarray(tables.nu, dtype=np.float64)
    dnu = np.asarray(tables.dnu, dtype=np.float64)
    kext = (np.asarray(tables.kabs) + (1.0 - np.asarray(tables.g)) * np.asarray(tables.ksca))  # (S, F)
    log_t = np.asarray(tables.log_t, dtype=np.float64)
    rows = log_t[::8]  # 200 rows: w varies smoothly in T
    wt = _dbdt_weights(nu, dnu, np.exp(rows))
    rho_cells = np.asarray(rho_cells, dtype=np.float64)
    T = np.asarray(T, dtype=np.float64)
    out = np.empty(T.shape[0])
    for a in range(0, T.shape[0], chunk):
        b = min(a + chunk, T.shape[0])
        chi = rho_cells[:, a:b].T @ kext  # (n, F)
        x = np.clip((np.log(np.maximum(T[a:b], 1e-3)) - rows[0]) / (rows[1] - rows[0]), 0, rows.size - 1 - 1e-9)
        i = x.astype(np.int64)
        fr = (x - i)[:, None]
        w = wt[i] * (1 - fr) + wt[i + 1] * fr
        with np.errstate(divide="ignore"):
            inv = np.sum(np.where(chi > 0, w / np.where(chi > 0, chi, 1.0), np.where(w > 0, np.inf, 0.0)), axis=1)
        out[a:b] = np.where(np.isfinite(inv) & (inv > 0), 1.0 / np.where(inv > 0, inv, 1.0), 0.0)
    return out


def _faces(grid):
    """Interior faces of the spherical grid (one hemisphere): flat cell indices a, b, the area and the
    distances d_a, d_b from the cell centres to the face; the grid's own edges have no face (no flux)."""
    nr, nt, nphi = grid.shape
    rw, tw, pw = (np.asarray(x, dtype=np.float64) for x in (grid.r_walls, grid.theta_walls, grid.phi_walls))
    rc, tc = grid.r_centres, grid.theta_centres
    pc = 0.5 * (pw[1:] + pw[:-1])
    dphi = np.diff(pw)
    idx = np.arange(nr * nt * nphi).reshape(nr, nt, nphi)
    faces = []
    # radial faces at r_walls[1:-1]
    A = (rw[1:-1, None, None] ** 2 * (np.cos(tw[:-1]) - np.cos(tw[1:]))[None, :, None] * dphi[None, None, :])
    A = np.broadcast_to(A, (nr - 1, nt, nphi))
    da = np.broadcast_to((rw[1:-1] - rc[:-1])[:, None, None], A.shape)
    db = np.broadcast_to((rc[1:] - rw[1:-1])[:, None, None], A.shape)
    faces.append((idx[:-1].ravel(), idx[1:].ravel(), A.ravel(), da.ravel(), db.ravel()))
    # theta faces at theta_walls[1:-1]
    if nt > 1:
        A = (np.sin(tw[1:-1])[None, :, None] * (0.5 * (rw[1:] ** 2 - rw[:-1] ** 2))[:, None, None]
             * dphi[None, None, :])
        A = np.broadcast_to(A, (nr, nt - 1, nphi))
        da = np.broadcast_to(rc[:, None, None] * (tw[1:-1] - tc[:-1])[None, :, None], A.shape)
        db = np.broadcast_to(rc[:, None, None] * (tc[1:] - tw[1:-1])[None, :, None], A.shape)
        faces.append((idx[:, :-1].ravel(), idx[:, 1:].ravel(), A.ravel(), da.ravel(), db.ravel()))
    # phi faces (periodic if the grid closes the circle)
    if nphi > 1:
        closed = abs((pw[-1] - pw[0]) - 2 * np.pi) < 1e-9
        k_a = np.arange(nphi if closed else nphi - 1)
        k_b = (k_a + 1) % nphi
        A = (0.5 * (rw[1:] ** 2 - rw[:-1] ** 2))[:, None, None] * np.diff(tw)[None, :, None] * np.ones(k_a.size)
        s = rc[:, None, None] * np.sin(tc)[None, :, None]
        wall = pw[k_a + 1]
        da = s * (wall - pc[k_a])[None, None, :]
        db = s * (np.where(k_b == 0, pc[0] + 2 * np.pi, pc[k_b]) - wall)[None, None, :]
        faces.append((idx[:, :, k_a].ravel(), idx[:, :, k_b].ravel(), np.broadcast_to(A, da.shape).ravel(),
                      da.ravel(), db.ravel()))
    return [np.concatenate(c) for c in zip(*faces)]


def _tau_from_pole(grid, chi):
    """Rosseland optical depth along theta from the disc's surface to each cell centre: from the
    pole (theta_walls[0]) on a mirrored grid; on a grid of both hemispheres (mirror False) from the
    nearer of its two theta edges, so that a southern cell's depth is not counted through the
    whole northern disc (which filled thin southern cells: case G's 20-40 au read 1.5x hot)."""
    dth = np.diff(np.asarray(grid.theta_walls, dtype=np.float64))
    d = chi * grid.r_centres[:, None, None] * dth[None, :, None]
    north = np.cumsum(d, axis=1) - 0.5 * d
    if grid.mirror:
        return north
    south = np.cumsum(d[:, ::-1], axis=1)[:, ::-1] - 0.5 * d
    return np.minimum(north, south)


def diffusion_fill(grid, rho, tables, temperature, t_error, heat_source=None, *, visits=None,
                   rel_max: float = REL_MAX, visits_min: int = VISITS_MIN, tau_min: float = TAU_MIN,
                   n_picard: int = N_PICARD, fill_mask=None, t_init=None, tau_all: float = TAU_ALL):
    """Monte Carlo temperatures with optically thick, poorly sampled cells replaced by the
    diffusion solution (module docstring). Returns (T (n_s, n_r, n_theta, n_phi) [K], DiffusionInfo).

    grid: SphericalGrid; rho: dust density (n_s, n_r, n_theta, n_phi); tables: the MC's
    ``DustTables``; temperature, t_error, visits: ``MCResult.temperature`` / ``t_error`` /
    ``visits``; heat_source: internal luminosity per cell [erg/s, both hemispheres of a mirrored
    grid] or None. fill_mask: fill exactly these cells (bool, grid shape) instead of choosing them
    (the half runs of an MC estimate use the full run's choice, so that their difference measures
    the full run's noise). tau_all: also fill every cell deeper than this Rosseland optical
    depth both from the pole and from the grid's inner edge, whatever its statistics. t_init: a starting temperature for the Picard iteration (grid or
    species x grid shape; e.g. the full run's filled answer)."""
    t0 = time.perf_counter()
    rho = np.asarray(rho, dtype=np.float64)
    T = np.array(temperature, dtype=np.float64)
    terr = np.asarray(t_error, dtype=np.float64)
    shape = grid.shape
    S = rho.shape[0]
    N = int(np.prod(shape))
    rho_tot = rho.sum(0)
    dust = rho_tot > 0
    # one temperature per cell for the boundary values: mass-weighted T^4 over species
    u_mc = np.sum(rho * T ** 4, axis=0) / np.where(dust, rho_tot, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(rho > 0, np.where(T > 0, terr / T, np.inf), 0.0).max(0)
    rel = np.where(np.isfinite(rel), rel, np.inf)
    if visits is not None:
        rel = np.where(np.asarray(visits) < visits_min, np.inf, rel)
    T_cell = u_mc ** 0.25
    rho_c = rho.reshape(S, N)
    if fill_mask is None:
        # optical depth from the pole with chi_R at the MC temperature, each (r, phi) column's mass-weighted
        # mean where a cell's own value is unreliable
        col_T = (np.sum(rho_tot * grid.volumes * T_cell, axis=1, keepdims=True)
                 / np.maximum(np.sum(rho_tot * grid.volumes, axis=1, keepdims=True), 1e-300))
        T_guess = np.maximum(np.where(rel > rel_max, np.broadcast_to(col_T, shape), T_cell), 3.0)
        chi = rosseland_extinction(tables, rho_c, T_guess.ravel()).reshape(shape)
        tau = _tau_from_pole(grid, chi)
        fill = dust & (rel > rel_max) & (tau > tau_min)
        if np.isfinite(tau_all):
            dr = np.diff(np.asarray(grid.r_walls, dtype=np.float64))[:, None, None] * chi
            tau_r = np.cumsum(dr, axis=0) - 0.5 * dr  # from the inner edge (the star's side)
            fill |= dust & (tau > tau_all) & (tau_r > tau_all)
    else:
        fill = dust & np.asarray(fill_mask, bool)
        T_guess = np.maximum(T_cell, 3.0)
    n_fill = int(fill.sum())
    hf = float(grid.hemisphere_factor)
    L = (np.zeros(shape) if heat_source is None else np.asarray(heat_source, dtype=np.float64)) / hf
    if n_fill == 0:
        return T, DiffusionInfo(fill, 0, int(dust.sum()), 0, 0.0, 0.0, 0.0, time.perf_counter() - t0)
    fa, fb, A, da, db = _faces(grid)
    fill_f, dust_f = fill.ravel(), dust.ravel()
    # unknown numbering
    num = -np.ones(N, dtype=np.int64)
    num[fill_f] = np.arange(n_fill)
    # keep faces touching a filled cell; orient so that a is the filled one
    swap = ~fill_f[fa] & fill_f[fb]
    fa, fb = np.where(swap, fb, fa), np.where(swap, fa, fb)
    da, db = np.where(swap, db, da), np.where(swap, da, db)
    keep = fill_f[fa]
    fa, fb, A, da, db = fa[keep], fb[keep], A[keep], da[keep], db[keep]
    both = fill_f[fb]
    vac = ~dust_f[fb]
    u_b = u_mc.ravel()[fb]
    T_f = T_guess.ravel().copy()
    start = T_guess if t_init is None else np.asarray(t_init, dtype=np.float64).reshape((-1,) + shape)[0]
    T_f[fill_f] = np.maximum(start.ravel()[fill_f], 3.0)
    need = fill_f.copy()
    need[fb] = True
    it, change = 0, np.inf
    for it in range(1, n_picard + 1):
        chi_all = np.zeros(N)
        chi_all[need] = rosseland_extinction(tables, rho_c[:, need], T_f[need])
        Da = 4 * const.SIGMA_SB / (3 * np.maximum(chi_all[fa], 1e-300))
        Db = 4 * const.SIGMA_SB / (3 * np.maximum(chi_all[fb], 1e-300))
        G_dir = A / (da / Da + db / Db)
        G_vac = A * const.SIGMA_SB / (0.75 * chi_all[fa] * da + 0.5)
        G = np.where(vac, G_vac, G_dir)
        ia = num[fa]
        ib = num[fb[both]]
        diag = np.bincount(ia, weights=G, minlength=n_fill) + np.bincount(ib, weights=G[both], minlength=n_fill)
        rhs = L.ravel()[fill_f] + np.bincount(ia[~both & ~vac], weights=(G * u_b)[~both & ~vac], minlength=n_fill)
        off = -G[both]
        M = sp.coo_matrix((np.concatenate([diag, off, off]),
                           (np.concatenate([np.arange(n_fill), ia[both], ib]),
                            np.concatenate([np.arange(n_fill), ib, ia[both]]))), shape=(n_fill, n_fill)).tocsc()
        # isolated filled regions without any boundary conductance and heating are singular: regularise
        M = M + sp.diags(np.where(diag > 0, 0.0, 1.0))
        u = _solve(M, rhs, None if (it == 1 and t_init is None) else T_f[fill_f] ** 4)
        if not np.all(np.isfinite(u)):
            break
        T_new = np.maximum(u, 0.0) ** 0.25
        change = float(np.max(np.abs(T_new - T_f[fill_f]) / np.maximum(T_new, 1e-30)))
        T_f[fill_f] = T_new
        if change < PICARD_TOL:
            break
    ok = np.isfinite(T_f[fill_f]).all()
    if not ok:  # keep the Monte Carlo answer rather than return NaN
        return T, DiffusionInfo(np.zeros(shape, bool), 0, int(dust.sum()), it, float("nan"), 0.0, 0.0,
                                time.perf_counter() - t0)
    u_all = u_mc.ravel().copy()
    u_all[fill_f] = T_f[fill_f] ** 4
    flux = np.sum(np.where(both, 0.0, G * (u_all[fa] - np.where(vac, 0.0, u_b))))
    Tout = T.reshape(S, N)
    Tout[:, fill_f] = T_f[fill_f][None, :]
    return Tout.reshape((S,) + shape), DiffusionInfo(
        fill, n_fill, int(dust.sum()), it, change, float(L.ravel()[fill_f].sum() * hf), float(flux * hf),
        time.perf_counter() - t0)
