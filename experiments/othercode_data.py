"""Test data sgdisc did not make: a self-gravitating disc whose temperatures and images come from
another radiative-transfer code (Hyperion, Robitaille 2011, A&A 536, A79; built from its source
release) and whose visibilities come from the CASA ALMA simulator (simobserve, tclean).

Only the density is sgdisc's: the Q = 2 disc of the model family being fitted (the published
conventions of Hall et al. 2016: log spirals of amplitude alpha_grav^1/2, sech^2 vertical profile;
the physical preset's disc; case D is case C with the hall2016 preset's),
cell-averaged on Hyperion's spherical grid, with sgdisc's size-averaged D03 opacity written in
Hyperion's dust format. Everything after that is the other codes: Hyperion's Monte Carlo
temperatures (Lucy iterations, modified random walk, star-only or star + accretion heating) and its
ray-traced image at the ALMA frequency; CASA's simobserve (C40-x, tsys-atm noise) and tclean.

Four steps, each in its own environment (none of the other codes is a dependency of sgdisc):

    python3 experiments/othercode_data.py inputs  --case A          # sgdisc's environment
    <hyperion venv>/bin/python experiments/othercode_data.py hyperion --case A
    <casa venv>/bin/python experiments/othercode_data.py casa --case A
    python3 experiments/othercode_data.py pack --case A              # -> tests/data/othercode/

How to build the other codes (once, outside the repository): Hyperion 0.9.11 from its source
release on PyPI (`pip download hyperion==0.9.11 --no-binary hyperion --no-deps`; needs gfortran,
HDF5 with Fortran bindings and an MPI compiler wrapper, e.g. Debian's gfortran, libhdf5-dev,
mpich); `./configure && make serial` (add -O2 to the FC line of the Makefile; `make sph_mpi`, with
-O2 on the FCMPI line, builds the MPI binary that HYPERION_MPI=<processes> runs), then
`pip install .` of the same tree into a venv with numpy < 2.4, h5py, astropy, and put
bin/ on PATH (or set HYPERION_BIN). CASA: ../shared/reference/casa/README.md.
Work files go to $OTHERCODE_WORK (default ./othercode_work, git-ignored).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
WORK = pathlib.Path(os.environ.get("OTHERCODE_WORK", ROOT / "othercode_work"))
PACK = ROOT / "tests" / "data" / "othercode"

AU = 1.495978707e13
PC = 3.0856775814913673e18
LSUN = 3.828e33
RSUN = 6.957e10
MSUN = 1.98840987e33
C_LIGHT = 2.99792458e10

# The cases: the disc (the physical preset unless "preset" says otherwise), the scene, the
# heating. Face-on, so PA sets only the spiral phase. Sizes kept so that each case's packed visibilities are ~1-3 MB.
CASES = {
    # Hall et al. (2016) Fig. 6.8a disc, star-only heating (as the report), C40-5 220 GHz 1 h.
    "A": dict(mdot_msun_yr=2.8e-7, r_out_au=100.0, m=10, heating="star", freq_ghz=220.0, array="alma.cycle4.5.cfg",
              time_s=3600.0, integration_s=60.0, dpc=140.0, n_photons=2_000_000, n_ray=20_000_000),
    # The same disc with accretion heating too (viscous dissipation as a distributed source).
    # NOT MADE (session 13; docs/fit.md, "Case B"): Hyperion's Lucy iterations cannot carry the
    # dissipation out of this disc's interior (column tau_Planck ~ 1e2-2e3 inside 10 au, midplane
    # cells tau 0.5-45 across, so its MRW, which needs gamma mean free paths to the nearest wall,
    # seldom starts), in any setting tried, on 2 MPI processes (n_mpi):
    #   star + dissipation, A's grid, MRW gamma 2, 1e6 interactions: 130-150 packets/s (serial);
    #   the same, gamma 1, 1e5 interactions, 2e5 packets x 4: 340-500 packets/s, 1.3 % of packets
    #     (~40 % of the dissipation's) killed; 20-35 % colder than case A at 12-50 au, where the
    #     dissipation is negligible (2e5 packets under-sample the star's heating; A has 2e6), face-on
    #     flux 0.415 Jy against A's 0.480: not usable;
    #   the dissipation alone with A's converged specific energy as Hyperion's 'additional' energy
    #     (star_energy_from; the star's absorbed energy per cell is then A's): 18 packets/s with 33 %
    #     killed on A's grid; 35/s, 13 % with the 8 midplane cells per side merged (merge_midplane);
    #     50/s, ~10 % with 10 merged and every second wall beyond (theta_stride = 2, below).
    # A packet killed after 1e5 interactions loses the rest of its residence in the interior, so the
    # interior would read too cold by an amount not measured. The next try: a diffusion treatment in
    # the other code (Hyperion's PDA did not finish on 4e5 cells; RADMC-3D's MRW is not available here).
    "B": dict(mdot_msun_yr=2.8e-7, r_out_au=100.0, m=10, heating="star+accretion", freq_ghz=220.0,
              array="alma.cycle4.5.cfg", time_s=3600.0, integration_s=60.0, dpc=140.0, n_photons=20_000,
              n_ray=20_000_000, n_iter=4, mrw_gamma=1.0, max_interactions=100_000, n_mpi=2, star_energy_from="A",
              merge_midplane=10, theta_stride=2),
    # A smaller, fainter disc (fewer visibilities: the CI case).
    "C": dict(mdot_msun_yr=1e-7, r_out_au=60.0, m=6, heating="star", freq_ghz=345.0, array="alma.cycle4.4.cfg",
              time_s=1200.0, integration_s=60.0, dpc=140.0, n_photons=4_000_000, n_iter=6, n_ray=10_000_000),
    # Case C's scene with the density of the other preset (hall2016: the published code's cooling,
    # EOS and alpha floor), so that each preset has a case whose truth it is.
    "D": dict(mdot_msun_yr=1e-7, r_out_au=60.0, m=6, heating="star", freq_ghz=345.0, array="alma.cycle4.4.cfg",
              time_s=1200.0, integration_s=60.0, dpc=140.0, n_photons=4_000_000, n_iter=6, n_ray=10_000_000,
              preset="hall2016"),
    # A fourth star-heated dataset for the calibration (session 13): a colder, less massive disc
    # than A (Mdot 5e-8, 80 au), m = 8, C40-5 at 230 GHz for 30 min; the packets of C and D.
    "E": dict(mdot_msun_yr=5e-8, r_out_au=80.0, m=8, heating="star", freq_ghz=230.0, array="alma.cycle4.5.cfg",
              time_s=1800.0, integration_s=60.0, dpc=140.0, n_photons=4_000_000, n_iter=6, n_ray=10_000_000,
              n_mpi=2),
    # Case E's scene with the hall2016 preset's density (a second dataset for that preset; cf. D).
    "F": dict(mdot_msun_yr=5e-8, r_out_au=80.0, m=8, heating="star", freq_ghz=230.0, array="alma.cycle4.5.cfg",
              time_s=1800.0, integration_s=60.0, dpc=140.0, n_photons=4_000_000, n_iter=6, n_ray=10_000_000,
              n_mpi=2, preset="hall2016"),
}
# Cases remade with 4x the packets per Lucy iteration (session 15; docs/fit.md, "The data remade"):
# F's last iteration left 21 % of its dusty cells unreached and changed by 0.96 at the 90th
# percentile, so whether its interior (and the hall2016 fits' +0.19-0.22 dex) was converged is
# tested by remaking it, and E and D the same way. Two iterations of 4x the packets (1.6e7), the first
# started from the original's temperatures (the azimuthal mean T(r, theta) of its pack, as
# Hyperion's initial specific energy): the same density, grid, dust, walk and scene, so the
# remake minus the original is the Monte Carlo's sampling alone.
# Session 16: A and C, the last originals (2e6 x 10 and 4e6 x 6 packets; 128 000 and 68 100 dusty
# cells unreached), remade the same way as J and K.
REMADE_FROM = {"G": "F", "H": "E", "I": "D", "J": "A", "K": "C"}
for _new, _old in REMADE_FROM.items():
    CASES[_new] = dict(CASES[_old], n_photons=4 * CASES[_old]["n_photons"], n_iter=2, n_mpi=2,
                       initial_temperature_from=_old)
# Hyperion's run settings (not the density's): taken from CASES as it is now by steps hyperion and pack
RUN_SETTINGS = ("n_photons", "n_iter", "mrw_gamma", "max_interactions", "n_mpi", "star_energy_from",
                "initial_temperature_from")
# (merge_midplane is the density's: step inputs reads it from CASES)
STAR = dict(mass_msun=1.0, radius_rsun=2.325, teff_k=4350.0)  # sgdisc's default star (Hall et al. 2016)
N_PIX = 256


def case_dir(case: str) -> pathlib.Path:
    d = WORK / f"case_{case}"
    d.mkdir(parents=True, exist_ok=True)
    return d


# ------------------------------------------------------------------------------------- step 1
def step_inputs(case: str) -> None:
    """sgdisc's part: the density of the model family on a full-sphere (r, theta, phi) grid, the
    dust opacity (sgdisc's size-averaged D03 Mie table) and the accretion heating per cell."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from sgdisc import dust as _dust
    from sgdisc import structure
    from sgdisc.disc import solve_disc
    from sgdisc.grid import SphericalGrid

    c = CASES[case]
    prof = solve_disc(c["mdot_msun_yr"], c["r_out_au"], mstar=STAR["mass_msun"], preset=c.get("preset", "physical"))
    r_in = float(prof.r[0])  # cm
    h_over_r = np.maximum(np.asarray(prof.h_sg), np.asarray(prof.h)) / np.asarray(prof.r)
    psi_max = min(5.0 * float(np.nanmax(h_over_r)), np.pi / 2 - 0.05)
    # r: log cells from r_in to 1.3 R_out; theta: 48 cells concentrated on the midplane, both
    # hemispheres (Hyperion has no mirror plane), empty caps; phi: 12 cells per arm.
    n_r = 110
    r_w = np.geomspace(r_in, 1.3 * float(prof.r[-1]), n_r + 1)
    n_half = 24
    dpsi = np.geomspace(1e-3, 1.0, n_half) * psi_max
    dpsi = np.concatenate([[0.0], dpsi])
    t_lo = np.pi / 2 - dpsi[::-1]
    theta_w = np.concatenate([[0.0], t_lo, (np.pi / 2 + dpsi)[1:], [np.pi]])
    k, stride = int(c.get("merge_midplane", 0)), int(c.get("theta_stride", 1))
    if k > 1 or stride > 1:  # coarser theta cells (for the MRW; CASES["B"]): a subset of the walls
        mid = theta_w.size // 2  # the wall at pi/2
        south = list(range(mid + max(k, 1), theta_w.size - 1, stride)) + [theta_w.size - 1]
        keep = sorted({2 * mid - j for j in south} | {mid} | set(south))
        theta_w = theta_w[keep]
    n_phi = 12 * int(c["m"])
    phi_w = np.linspace(0.0, 2 * np.pi, n_phi + 1)
    grid = SphericalGrid(r_walls=r_w, theta_walls=theta_w, phi_walls=phi_w, mirror=False)
    spiral = structure.make_spiral_params(m=int(c["m"]))
    dustp = _dust.make_dust_params(n_dust=1)
    model = structure.build_disc_model(prof, grid, spiral=spiral, dust=dustp)
    rho_d = np.asarray(model.rho_dust)[0] if np.ndim(model.rho_dust) == 4 else np.asarray(model.rho_dust)

    table = _dust.load_opacity_table()
    kabs, ksca, g = [np.asarray(x) for x in _dust.size_averaged_opacity(dustp.a_min, dustp.a_max, dustp.q, table)]
    lam = table.lam_um

    # Accretion heating: viscous dissipation per unit area (both faces) Q+ = 9/4 nu Sigma Omega^2
    # = 3 Mdot Omega^2 / (4 pi) for a steady disc (nu Sigma = Mdot / 3 pi), spread over the
    # column with the density, i.e. per gram of dust q+ = Q+ / Sigma_dust (uniform in z).
    R_c = (grid.r_centres[:, None, None] * np.sin(0.5 * (theta_w[1:] + theta_w[:-1]))[None, :, None])
    G = 6.674e-8
    omega2 = G * STAR["mass_msun"] * MSUN / R_c ** 3
    mdot = c["mdot_msun_yr"] * MSUN / 3.15576e7
    sig_d = np.interp(R_c, np.asarray(prof.r), np.asarray(prof.sigma) * dustp.dust_to_gas, right=0.0)
    q_per_g = np.where(sig_d > 0, 3 * mdot * omega2 / (4 * np.pi) / np.maximum(sig_d, 1e-300), 0.0)
    q_per_g = np.broadcast_to(q_per_g, rho_d.shape) * (rho_d > 0)
    vol = np.asarray(grid.volumes)
    t_guess = np.interp(R_c, np.asarray(prof.r), np.asarray(prof.temperature))  # for the sources' spectra
    t_guess = np.broadcast_to(t_guess, rho_d.shape)
    l_acc = float(np.sum(q_per_g * rho_d * vol))
    out = case_dir(case) / "inputs.npz"
    np.savez(out, r_walls=r_w, theta_walls=theta_w, phi_walls=phi_w, rho_dust=rho_d, lam_um=lam,
             kabs=kabs, ksca=ksca, g=g, q_acc_per_g=q_per_g, t_guess=t_guess, volumes=vol, l_acc=l_acc,
             mass_dust_g=float(np.sum(rho_d * vol)), case=json.dumps(c), star=json.dumps(STAR))
    print(f"case {case}: grid {grid.shape} ({grid.n_cells} cells), r {r_in / AU:.3g}-{r_w[-1] / AU:.3g} au, "
          f"psi_max {psi_max:.3f}, dust mass {np.sum(rho_d * vol) / MSUN:.3e} Msun, L_acc {l_acc / LSUN:.3g} Lsun, "
          f"kabs(1.3 mm) {np.interp(1300.0, lam, kabs):.3g} cm^2/g -> {out}")


# ------------------------------------------------------------------------------------- step 2
def _hyperion_dust(path, d, scattering: bool):
    from hyperion.dust import IsotropicDust

    # extended from the table's 3 mm to 3 cm as power laws through its last two points (map
    # sources of cold cells emit there; Hyperion refuses photons outside the dust's range)
    lam, kabs, ksca0, g = d["lam_um"], d["kabs"], d["ksca"], d["g"]
    if lam[-1] < 3e4:
        lam_x = np.geomspace(lam[-1], 3e4, 12)[1:]
        slope = lambda k: np.log(k[-1] / k[-2]) / np.log(lam[-1] / lam[-2])  # noqa: E731
        kabs = np.concatenate([kabs, kabs[-1] * (lam_x / lam[-1]) ** slope(kabs)])
        ksca0 = np.concatenate([ksca0, ksca0[-1] * (lam_x / lam[-1]) ** slope(ksca0)])
        g = np.concatenate([g, np.full(lam_x.size, g[-1])])
        lam = np.concatenate([lam, lam_x])
    nu = C_LIGHT / (lam * 1e-4)
    ksca = ksca0 * (1.0 - g) if scattering else np.zeros_like(ksca0)  # isotropic, reduced
    chi = kabs + ksca
    order = np.argsort(nu)
    dust = IsotropicDust(nu[order], (ksca / chi)[order], chi[order])
    dust.set_lte_emissivities(n_temp=1200, temp_min=2.0, temp_max=2000.0)
    dust.write(str(path))


def _to_hyp(a):
    """sgdisc (r, theta, phi) -> Hyperion (phi, theta, r), with an empty first radial cell from
    r = 0 to the inner rim (Hyperion's spherical grid starts at the origin, where the star is)."""
    a = np.asarray(a)
    a = np.concatenate([np.zeros_like(a[:1]), a], axis=0)
    return np.ascontiguousarray(a.transpose(2, 1, 0))


def _hyp_r_walls(r_walls):
    return np.concatenate([[0.0], r_walls])


def _unreached(q, rho):
    """Dusty cells at the floor of q (specific energy or temperature): no packet reached them."""
    dusty = rho > 0
    floor = float(np.min(q[dusty])) if dusty.any() else 0.0
    return dusty & (q <= floor * (1 + 1e-6))


def _fill_columns(q, unreached):
    """q with each unreached cell given the value of the nearest reached cell towards the surface
    along axis 1 (theta, pole to midplane in each hemisphere; the same axis in sgdisc's (r, theta,
    phi) and Hyperion's (phi, theta, r) order)."""
    q = np.array(q, dtype=np.float64)
    if not unreached.any():
        return q
    n_t = q.shape[1]
    for order in (list(range(0, n_t // 2)), list(range(n_t - 1, n_t // 2 - 1, -1))):
        last = q[:, order[0], :].copy()
        for j in order:
            bad = unreached[:, j, :]
            q[:, j, :] = np.where(bad, last, q[:, j, :])
            last = q[:, j, :].copy()
    return q


def _star_specific_energy(case: str, d: dict, rho_h) -> np.ndarray:
    """Case ``case``'s final Lucy specific energy on this case's grid (Hyperion's order): its
    unreached dusty cells filled from their column as for its image, and, where this grid merges
    that case's midplane theta cells, their mass-weighted mean (the absorbed energy conserved).
    The case must have the same r and phi walls, theta walls that include these, and the same
    density in the cells the grids share."""
    from hyperion.model import ModelOutput

    src = case_dir(case)
    ds = np.load(src / "inputs.npz")
    for k in ("r_walls", "phi_walls"):
        if not np.array_equal(ds[k], d[k]):
            raise ValueError(f"star_energy_from = {case!r}: its {k} differs from this case's")
    tw_s, tw = ds["theta_walls"], d["theta_walls"]
    idx = np.array([int(np.argmin(np.abs(tw_s - t))) for t in tw])  # the same walls, to rounding
    if not np.allclose(tw_s[idx], tw, rtol=0, atol=1e-12):
        raise ValueError(f"star_energy_from = {case!r}: this case's theta walls are not a subset of its")
    q = ModelOutput(str(src / "temp.rtout")).get_quantities()
    se = q["specific_energy"].array
    se = np.array(se[0] if isinstance(se, list) else se, dtype=np.float64)
    se = _fill_columns(se, _unreached(se, _to_hyp(ds["rho_dust"]))).transpose(2, 1, 0)[1:]  # sgdisc's order
    mass = ds["rho_dust"] * ds["volumes"]
    out = np.zeros(d["rho_dust"].shape)
    for j in range(tw.size - 1):
        sl = slice(idx[j], idx[j + 1])
        if idx[j + 1] - idx[j] == 1 and not np.allclose(ds["rho_dust"][:, sl][:, 0], d["rho_dust"][:, j], rtol=1e-9,
                                                          atol=0):
            raise ValueError(f"star_energy_from = {case!r}: the density differs in theta cell {j}")
        m_j = mass[:, sl].sum(axis=1)
        out[:, j] = np.where(m_j > 0, (se[:, sl] * mass[:, sl]).sum(axis=1) / np.maximum(m_j, 1e-300), 0.0)
    return _to_hyp(out)


def _initial_specific_energy(case: str, d: dict, dust_file) -> np.ndarray:
    """Hyperion's specific energy (its order) of case ``case``'s packed azimuthal-mean temperature
    T(r, theta) (tests/data/othercode/case_<case>/temperature.npz; unreached cells already filled
    from their column), broadcast over phi, through this dust's LTE emissivities. The pack must
    have this case's r and theta walls."""
    from hyperion.dust import SphericalDust

    z = np.load(PACK / f"case_{case}" / "temperature.npz")
    if not (np.allclose(z["r_walls_au"] * AU, d["r_walls"], rtol=1e-12) and np.allclose(z["theta_walls"], d["theta_walls"], rtol=0, atol=1e-12)):
        raise ValueError(f"initial_temperature_from = {case!r}: its pack has other r or theta walls")
    dust = SphericalDust(str(dust_file))
    t = np.broadcast_to(z["t_r_theta_k"][:, :, None], d["rho_dust"].shape)
    se = np.asarray(dust.temperature2specific_energy(np.clip(t, 2.0, 2000.0)), dtype=np.float64)
    return _to_hyp(np.where(d["rho_dust"] > 0, se, 0.0))


def _log_wall_s(log) -> float:
    """Wall seconds between Hyperion's 'Started on' and 'Ended on' lines (same day)."""
    import re

    t = [re.search(r"at (\d+):(\d+):(\d+)", ln) for ln in pathlib.Path(log).read_text().splitlines()
         if ln.strip().startswith(("Started on", "Ended on"))]
    (h0, m0, s0), (h1, m1, s1) = (tuple(int(x) for x in g.groups()) for g in (t[0], t[-1]))
    return float((h1 - h0) * 3600 + (m1 - m0) * 60 + (s1 - s0)) % 86400.0


def _count_killed(log):
    """Packets Hyperion killed for exceeding the maximum number of interactions (its log warnings)."""
    try:
        return sum("maximum number of interactions" in ln for ln in pathlib.Path(log).read_text().splitlines())
    except OSError:
        return -1


def _run_hyperion(model, wd, name):
    """Write ``name``.rtin, run Hyperion (log in ``name``.log), return (ModelOutput, wall seconds)."""
    from hyperion.model import ModelOutput

    model.set_copy_input(False)
    model.write(str(wd / f"{name}.rtin"), overwrite=True)
    t0 = time.perf_counter()
    n_mpi = int(os.environ.get("HYPERION_MPI", "0"))  # processes for Hyperion's MPI build (hyperion_sph_mpi)
    model.run(str(wd / f"{name}.rtout"), logfile=str(wd / f"{name}.log"), mpi=n_mpi > 1, n_processes=max(n_mpi, 1),
              overwrite=True)
    return ModelOutput(str(wd / f"{name}.rtout")), time.perf_counter() - t0


def step_hyperion(case: str, reuse: bool = False) -> None:
    """Hyperion's part. Run 1: Lucy iterations with the modified random walk and the PDA for the
    temperatures (isotropic scattering with the reduced albedo), from the star (a point source)
    and, for 'accretion' cases, the viscous dissipation as map sources binned by temperature.
    Run 2: the monochromatic ray-traced image at the observing frequency, face-on, with run 1's
    temperatures and absorption-only dust (the emission model the fit assumes; scattering at
    ALMA wavelengths is a separate question)."""
    from hyperion.model import Model

    hb = os.environ.get("HYPERION_BIN")
    if hb:
        os.environ["PATH"] = hb + os.pathsep + os.environ["PATH"]
    wd = case_dir(case)
    d = dict(np.load(wd / "inputs.npz"))
    c = json.loads(str(d["case"]))
    # the packet budget is Hyperion's setting, not the density's: take it from CASES as it is now
    # (case D was remade with 4e6 packets x 6 iterations: the Lucy differences reach their noise
    # level by iteration 6, and the unreached interior shrinks only with packets per iteration)
    c.update({k: CASES[case][k] for k in RUN_SETTINGS if k in CASES[case]})
    if os.environ.get("HYPERION_MPI") is None and c.get("n_mpi", 1) > 1:
        os.environ["HYPERION_MPI"] = str(int(c["n_mpi"]))
    st = json.loads(str(d["star"]))
    _hyperion_dust(wd / "dust_sca.hdf5", d, True)
    _hyperion_dust(wd / "dust_abs.hdf5", d, False)
    rho = _to_hyp(d["rho_dust"])

    m = Model()
    m.set_spherical_polar_grid(_hyp_r_walls(d["r_walls"]), d["theta_walls"], d["phi_walls"])
    star_from = c.get("star_energy_from")
    if star_from:  # the star's heating: that case's converged specific energy, added at every iteration
        m.add_density_grid(rho, str(wd / "dust_sca.hdf5"), specific_energy=_star_specific_energy(star_from, d, rho))
        m.set_specific_energy_type("additional")
    elif c.get("initial_temperature_from"):  # Lucy's first iteration starts from that case's packed T
        m.add_density_grid(rho, str(wd / "dust_sca.hdf5"),
                           specific_energy=_initial_specific_energy(c["initial_temperature_from"], d, wd / "dust_sca.hdf5"))
        m.set_specific_energy_type("initial")
    else:
        m.add_density_grid(rho, str(wd / "dust_sca.hdf5"))
    if not star_from:
        lum = 4 * np.pi * (st["radius_rsun"] * RSUN) ** 2 * 5.670374419e-5 * st["teff_k"] ** 4
        m.add_point_source(luminosity=lum, temperature=st["teff_k"], position=(0.0, 0.0, 0.0))
    n_map = 0
    if "accretion" in c["heating"]:
        lcell = d["q_acc_per_g"] * d["rho_dust"] * d["volumes"]
        tg = np.maximum(d["t_guess"], 5.0)
        edges = np.geomspace(tg[lcell > 0].min() * 0.999, tg[lcell > 0].max() * 1.001, 6)
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = (lcell > 0) & (tg >= lo) & (tg < hi)
            if not sel.any():
                continue
            src = m.add_map_source()
            src.luminosity = float(lcell[sel].sum())
            src.temperature = float(np.sqrt(lo * hi))
            src.map = _to_hyp(np.where(sel, lcell, 0.0))
            n_map += 1
    m.set_n_initial_iterations(int(c.get("n_iter", 10)))
    m.set_convergence(True, percentile=99.0, absolute=2.0, relative=1.02)
    m.set_mrw(True, gamma=float(c.get("mrw_gamma", 2.0)))
    m.set_max_interactions(int(c.get("max_interactions", 1_000_000)))
    m.set_pda(False)  # Hyperion's iterative PDA does not finish on 4e5+ cells in reasonable time
    m.set_n_photons(initial=int(c["n_photons"]), imaging=0)
    m.conf.output.output_specific_energy = "all"  # every Lucy iteration, for the convergence record
    if reuse and (wd / "temp.rtout").exists():  # a finished run 1 (its log has the wall time)
        from hyperion.model import ModelOutput

        out, t_mc = ModelOutput(str(wd / "temp.rtout")), _log_wall_s(wd / "temp.log")
    else:
        out, t_mc = _run_hyperion(m, wd, "temp")
    q = out.get_quantities()
    import h5py

    with h5py.File(wd / "temp.rtout", "r") as f:  # Lucy iterations written: iteration_00001 ...
        n_done = max(int(k.split("_")[1]) for k in f.keys() if k.startswith("iteration_"))
    t_prev = None
    if n_done >= 2:
        qp = out.get_quantities(iteration=n_done - 2)  # 0-based: the one before the last
        tp = qp["temperature"].array
        t_prev = np.asarray(tp[0] if isinstance(tp, list) else tp, dtype=np.float64).transpose(2, 1, 0)[1:]
    se = q["specific_energy"].array[0] if isinstance(q["specific_energy"].array, list) else q["specific_energy"].array
    temp = q["temperature"].array[0] if isinstance(q["temperature"].array, list) else q["temperature"].array

    # Cells no packet reached keep Hyperion's minimum: give them the specific energy of the
    # nearest reached cell towards the surface in their (r, phi) column (the isothermal interior
    # of a passively heated disc; in accretion-heated cells the map sources emit, so they are reached)
    se = np.array(se, dtype=np.float64)
    rho_h = rho
    unreached = _unreached(se, rho_h)
    se = _fill_columns(se, unreached)
    n_filled = int(unreached.sum())
    temp = np.asarray(temp, dtype=np.float64)
    lam_obs = C_LIGHT / (c["freq_ghz"] * 1e9) * 1e4
    m2 = Model()
    m2.set_spherical_polar_grid(_hyp_r_walls(d["r_walls"]), d["theta_walls"], d["phi_walls"])
    m2.add_density_grid(rho, str(wd / "dust_abs.hdf5"), specific_energy=np.asarray(se))
    m2.set_n_initial_iterations(0)
    m2.set_raytracing(True)
    m2.set_monochromatic(True, wavelengths=[lam_obs])
    im = m2.add_peeled_images(sed=False, image=True)
    im.set_viewing_angles([0.0], [0.0])
    im.set_image_size(N_PIX, N_PIX)
    half = 1.2 * c["r_out_au"] * AU
    im.set_image_limits(-half, half, -half, half)
    m2.set_n_photons(imaging_sources=0, imaging_dust=0, raytracing_sources=0, raytracing_dust=int(c["n_ray"]))
    out2, t_im = _run_hyperion(m2, wd, "image")
    img = out2.get_image(units="Jy", distance=c["dpc"] * PC)
    # run 1's temperatures as Hyperion wrote them (unreached cells at the floor); step 'pack'
    # fills them the way the specific energies were filled for the image
    jy_px = np.asarray(img.val)[0, :, :, 0]  # (y, x) Jy per pixel
    np.savez(wd / "hyperion.npz", jy_per_pixel=jy_px, pixel_au=2 * half / N_PIX / AU,
             temperature=np.asarray(temp).transpose(2, 1, 0)[1:], lam_um=lam_obs, t_mc_s=t_mc, t_image_s=t_im,
             n_map_sources=n_map, n_unreached_filled=n_filled, n_cells_with_dust=int((rho_h > 0).sum()),
             n_photons=int(c["n_photons"]), n_iter=int(c.get("n_iter", 10)),
             mrw_gamma=float(c.get("mrw_gamma", 2.0)), max_interactions=int(c.get("max_interactions", 1_000_000)),
             n_killed=_count_killed(wd / "temp.log"), n_iter_done=n_done,
             temperature_prev=t_prev if t_prev is not None else np.zeros(0))
    _write_sky_fits(wd / "sky.fits", jy_px, 2 * half / N_PIX / AU, c["dpc"], c["freq_ghz"])
    print(f"case {case}: Hyperion MC {t_mc:.0f} s ({n_map} map sources; {n_filled} of {int((rho_h > 0).sum())} "
          f"dusty cells unreached, filled from their column), image {t_im:.0f} s; "
          f"F_nu = {jy_px.sum():.4g} Jy at {c['freq_ghz']:g} GHz, peak {jy_px.max():.3g} Jy/px")


def _write_sky_fits(path, jy_px, pixel_au, dpc, freq_ghz):
    """The sky model as simobserve reads it: Jy/pixel, RA---SIN/DEC--SIN/FREQ/STOKES, the disc centre
    on the pixel corner at the image centre (CRPIX N/2 + 0.5), J2000 16h00m -24d (transit at 89 deg
    elevation at refdate 2014/05/21 for ALMA's latitude is not needed: simobserve uses hourangle)."""
    from astropy.io import fits

    n = jy_px.shape[0]
    pix_deg = pixel_au / dpc / 3600.0
    h = fits.Header()
    h["BUNIT"] = "Jy/pixel"
    for i, (ct, crv, cd, crp, cu) in enumerate([("RA---SIN", 240.0, -pix_deg, n / 2 + 0.5, "deg"),
                                                ("DEC--SIN", -24.0, pix_deg, n / 2 + 0.5, "deg"),
                                                ("FREQ", freq_ghz * 1e9, 7.5e9, 1.0, "Hz"),
                                                ("STOKES", 1.0, 1.0, 1.0, "")], start=1):
        h[f"CTYPE{i}"], h[f"CRVAL{i}"], h[f"CDELT{i}"], h[f"CRPIX{i}"], h[f"CUNIT{i}"] = ct, crv, cd, crp, cu
    h["EQUINOX"] = 2000.0
    h["RADESYS"] = "FK5"
    h["ORIGIN"] = "Hyperion 0.9.11 via sgdisc experiments/othercode_data.py"
    fits.writeto(path, jy_px[None, None].astype(np.float32), h, overwrite=True)


def step_sky(case: str) -> None:
    """The sky FITS from Hyperion's image (also done at the end of step 'hyperion')."""
    wd = case_dir(case)
    h = np.load(wd / "hyperion.npz")
    c = json.loads(str(np.load(wd / "inputs.npz")["case"]))
    _write_sky_fits(wd / "sky.fits", h["jy_per_pixel"], float(h["pixel_au"]), c["dpc"], c["freq_ghz"])


# ------------------------------------------------------------------------------------- step 3
def step_casa(case: str) -> None:
    """CASA's part: simobserve (tsys-atm noise, PWV 1.262 mm, 60 s integrations, transit) of the
    Hyperion sky, the noisy visibilities exported as UVFITS, and a tclean image (Briggs 0.5,
    Hogbom to 3 x the natural-weight thermal RMS, circular mask 1.15 R_out) exported as FITS."""
    from casatasks import exportfits, exportuvfits, simobserve, tclean
    from casatools import table

    wd = case_dir(case)
    c = json.loads(str(np.load(wd / "inputs.npz")["case"]))
    os.chdir(wd)
    proj = "sim"
    cfg = c["array"]
    t0 = time.perf_counter()
    simobserve(project=proj, skymodel=str(wd / "sky.fits"), integration=f"{c['integration_s']:g}s", obsmode="int",
               antennalist=cfg, refdate="2014/05/21", hourangle="transit", totaltime=f"{c['time_s']:g}s",
               thermalnoise="tsys-atm", user_pwv=1.262, t_ground=270.0, seed=4242, graphics="none",
               overwrite=True, verbose=False)
    t_sim = time.perf_counter() - t0
    base = os.path.join(proj, f"{proj}.{cfg[:-4]}")
    # simobserve leaves SIGMA = WEIGHT = 1: the noise it added is measured from the noisy minus the
    # noise-free MS (per real/imaginary part, both polarisations) and written into SIGMA and
    # WEIGHT = 1/sigma^2, as a calibrated ALMA dataset carries it
    tb = table()
    tb.open(base + ".ms")
    clean_vis = tb.getcol("DATA")
    tb.close()
    tb.open(base + ".noisy.ms", nomodify=False)
    noisy = tb.getcol("DATA")
    uvw = tb.getcol("UVW")
    a1, a2 = tb.getcol("ANTENNA1"), tb.getcol("ANTENNA2")
    cross = a1 != a2
    diff = (noisy - clean_vis)[:, 0, cross]
    sig_vis = float(np.sqrt(0.5 * (np.var(diff.real) + np.var(diff.imag))))
    npol, nrow = noisy.shape[0], noisy.shape[2]
    tb.putcol("SIGMA", np.full((npol, nrow), sig_vis))
    tb.putcol("WEIGHT", np.full((npol, nrow), 1.0 / sig_vis**2))
    tb.close()
    n_rows = int(cross.sum())
    rms_nat = sig_vis / np.sqrt(2.0 * n_rows)  # Stokes I, natural weighting, 2 polarisations
    b_max = float(np.max(np.hypot(uvw[0], uvw[1])))
    lam_m = 2.99792458e8 / (c["freq_ghz"] * 1e9)
    beam_arcsec = lam_m / b_max * 206264.806
    cell = beam_arcsec / 6.0
    r_out_arcsec = c["r_out_au"] / c["dpc"]
    imsize = int(2 ** np.ceil(np.log2(4 * r_out_arcsec / cell)))
    if os.path.exists("vis.uvfits"):
        os.remove("vis.uvfits")
    exportuvfits(vis=base + ".noisy.ms", fitsfile="vis.uvfits", datacolumn="data")
    t0 = time.perf_counter()
    for ext in ("image", "model", "residual", "psf", "pb", "sumwt", "mask"):
        shutil.rmtree(f"tc.{ext}", ignore_errors=True)
    thr = 3.0 * 1.1 * rms_nat  # Briggs 0.5 costs ~10 % in RMS over natural (../shared/reference/casa)
    tclean(vis=base + ".noisy.ms", imagename="tc", imsize=imsize, cell=f"{cell}arcsec", specmode="mfs", stokes="I",
           weighting="briggs", robust=0.5, niter=100000, gain=0.1, threshold=f"{thr}Jy", usemask="user",
           mask=f"circle[[{imsize // 2}pix,{imsize // 2}pix],{1.15 * r_out_arcsec / cell}pix]", gridder="standard",
           deconvolver="hogbom")
    t_clean = time.perf_counter() - t0
    exportfits(imagename="tc.image", fitsimage="tclean.fits", overwrite=True)
    info = dict(casa="casatools/casatasks 6.7.0.31", simobserve_s=t_sim, tclean_s=t_clean, n_rows=n_rows,
                sigma_vis_jy=sig_vis, rms_natural_jy_beam=rms_nat, clean_threshold_jy=thr, cell_arcsec=cell,
                imsize=imsize, b_max_m=b_max, config=cfg, pwv_mm=1.262)
    (wd / "casa.json").write_text(json.dumps(info, indent=1))
    print(f"case {case}: simobserve {t_sim:.0f} s, tclean {t_clean:.0f} s, {n_rows} rows, sigma_vis {sig_vis * 1e3:.2f} mJy, "
          f"natural RMS {rms_nat * 1e6:.1f} uJy/beam, beam ~{beam_arcsec:.3f}\"")


# ------------------------------------------------------------------------------------- step 4
def _convergence(h, rho, vol):
    """How far Lucy's iteration had converged: the last two iterations' temperatures in dusty
    cells (|dT|/T median and 90th percentile; the mass-weighted mean T ratio), or None."""
    if "temperature_prev" not in h.files or h["temperature_prev"].size == 0:
        return None
    T, Tp = h["temperature"], h["temperature_prev"]
    ok = (rho > 0) & (Tp > 0) & (T > 0)
    rel = np.abs(T[ok] / Tp[ok] - 1.0)
    w = (rho * vol)[ok]
    return {"median_abs_rel_change": float(np.median(rel)), "p90_abs_rel_change": float(np.quantile(rel, 0.9)),
            "mass_weighted_mean_t_ratio": float(np.sum(w * T[ok]) / np.sum(w * Tp[ok]))}


def step_pack(case: str) -> None:
    """Copy the products into tests/data/othercode/case_<X>/: CASA's noisy visibilities (vis.uvfits)
    and tclean image (tclean.fits), Hyperion's sky model (sky.fits, Jy/pixel), Hyperion's midplane
    temperatures (temperature.npz: the azimuthal mean of the two cells on the midplane, the
    mass-weighted column mean, vs R, and the azimuthal means T(r, theta), rho_dust(r, theta)) and truth.json (every input and run setting, timings)."""
    wd = case_dir(case)
    dst = PACK / f"case_{case}"
    dst.mkdir(parents=True, exist_ok=True)
    d = np.load(wd / "inputs.npz")
    h = np.load(wd / "hyperion.npz")
    c = json.loads(str(d["case"]))
    c.update({k: CASES[case][k] for k in RUN_SETTINGS if k in CASES[case]})
    c.update({k: int(h[k]) for k in ("n_photons", "n_iter") if k in h.files})  # as Hyperion ran
    casa = json.loads((wd / "casa.json").read_text())
    for f in ("vis.uvfits", "tclean.fits", "sky.fits"):
        shutil.copy(wd / f, dst / f)
    T = h["temperature"]  # (r, theta, phi), sgdisc's order, without Hyperion's empty first cell
    rho = d["rho_dust"]
    T = _fill_columns(T, _unreached(T, rho))  # as the specific energies were filled for the image
    tw = d["theta_walls"]
    n_t = tw.size - 1
    mid = [n_t // 2 - 1, n_t // 2]
    r_c = np.sqrt(d["r_walls"][1:] * d["r_walls"][:-1])
    w = rho * d["volumes"]
    t_mid = T[:, mid, :].mean(axis=(1, 2))
    t_col = (T * w).sum(axis=(1, 2)) / np.maximum(w.sum(axis=(1, 2)), 1e-300)
    np.savez_compressed(dst / "temperature.npz", r_au=r_c / AU, t_midplane_k=t_mid, t_mass_weighted_k=t_col,
                        r_walls_au=d["r_walls"] / AU, theta_walls=tw, t_r_theta_k=T.mean(axis=2),
                        rho_dust_r_theta=rho.mean(axis=2))
    truth = dict(case=case, mdot_msun_yr=c["mdot_msun_yr"], r_out_au=c["r_out_au"], m=c["m"], preset=c.get("preset", "physical"),
                 spiral=dict(a_au=13.5, b=0.38, amplitude="alpha"), incl_deg=0.0, pa_note="face-on: PA sets the spiral phase",
                 dpc=c["dpc"], freq_ghz=c["freq_ghz"], heating=c["heating"], star=STAR,
                 dust=dict(a_min_um=0.1, a_max_um=2000.0, q=3.5, dust_to_gas=0.01, table="sgdisc D03 astrosilicate Mie",
                           mass_msun=float(d["mass_dust_g"]) / MSUN),
                 grid=dict(n_r=int(d["r_walls"].size - 1), n_theta=int(n_t), n_phi=int(d["phi_walls"].size - 1)),
                 l_acc_lsun=float(d["l_acc"]) / LSUN,
                 hyperion=dict(version="0.9.11", n_photons_per_iteration=int(c["n_photons"]), n_raytracing_dust=c["n_ray"],
                               mrw=True, pda=False, mrw_gamma=float(h["mrw_gamma"]) if "mrw_gamma" in h.files else 2.0,
                               max_interactions=int(h["max_interactions"]) if "max_interactions" in h.files else 1_000_000,
                               mpi_processes=int(c.get("n_mpi", 1)),
                               star_heating=(f"case {c['star_energy_from']}'s converged specific energy, Hyperion's "
                                             "'additional' specific energy (added at every Lucy iteration); the "
                                             "iterations' packets are the dissipation's") if c.get("star_energy_from")
                               else "point source, in every Lucy iteration",
                               initial_specific_energy=(f"case {c['initial_temperature_from']}'s packed azimuthal-mean "
                                                        "T(r, theta)") if c.get("initial_temperature_from") else "none",
                               n_lucy_iterations_run=int(h["n_iter_done"]) if "n_iter_done" in h.files else None,
                               last_two_iterations=_convergence(h, d["rho_dust"], d["volumes"]),
                               n_packets_killed_max_interactions=int(h["n_killed"]) if "n_killed" in h.files else None, max_iterations=int(c.get("n_iter", 10)), convergence="99th percentile, 2x abs, 1.02 rel",
                               scattering_for_temperatures="isotropic, ksca (1 - g)",
                               image="monochromatic ray tracing, absorption-only dust, 256 px",
                               t_mc_s=float(h["t_mc_s"]), t_image_s=float(h["t_image_s"]),
                               flux_jy=float(h["jy_per_pixel"].sum()),
                               n_cells_unreached_filled=int(h["n_unreached_filled"]),
                               n_cells_with_dust=int(h["n_cells_with_dust"])),
                 casa=casa)
    (dst / "truth.json").write_text(json.dumps(truth, indent=1))
    sizes = {f.name: f.stat().st_size for f in dst.iterdir()}
    print(f"case {case} -> {dst}: " + ", ".join(f"{k} {v / 1e6:.2f} MB" for k, v in sorted(sizes.items())))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("step", choices=["inputs", "hyperion", "sky", "casa", "pack"])
    ap.add_argument("--case", default="A", choices=sorted(CASES))
    ap.add_argument("--reuse", action="store_true", help="hyperion: reuse a finished temperature run (temp.rtout)")
    a = ap.parse_args()
    if a.step == "hyperion":
        step_hyperion(a.case, reuse=a.reuse)
    else:
        globals()[f"step_{a.step}"](a.case)
