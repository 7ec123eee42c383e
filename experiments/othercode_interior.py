"""Which optically thick interior is right? (issue 16; docs/fit.md, "Where the hall2016 bias comes
from".) Two checks on an other-code case (default F):

  walk     sgdisc's Monte Carlo on the mirrored half of Hyperion's grid (one phi cell, no diffusion
           fill-in), with the modified random walk's region as sgdisc's default (a block of cells
           within 2x in density), the cell alone (mrw_region 1: Min et al. 2009, as Hyperion's),
           and no walk: T at 5 au in the midplane and 5, 14, 19 cells up, beside Hyperion's
           (temperature.npz). A converged, unbiased scheme gives the same T in cells both reach.
  fill     the fit's full model at the truth on its own grid (sgdisc.fit_mc.full_model_image) with
           the diffusion fill-in at tau > 3 (default), 30, 300, none, and none with the
           cell-limited walk: I(R) / I_Hyperion in annuli 1.5-3-6-12-24 au.

    python3 experiments/othercode_interior.py [--case F] [--packets 300000 3000000] [--only walk|fill]
                                              [--radius 5]

Prints the tables (a one-off check: no JSON, no figure).
"""

from __future__ import annotations

import argparse
import functools
import json
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
DATA = ROOT / "tests" / "data" / "othercode"


def _setup(case):
    import jax

    jax.config.update("jax_enable_x64", True)
    from sgdisc import constants as const
    from sgdisc import rt

    truth = json.loads((DATA / f"case_{case}" / "truth.json").read_text())
    sd = truth["star"]
    star = rt.Star(sd["radius_rsun"] * const.R_SUN, sd["teff_k"], sd["mass_msun"] * const.M_SUN)
    return truth, star


def walk(case: str, packets: list, radius_au: float = 5.0) -> None:
    import jax

    import othercode_data as ocd
    from sgdisc import dust as _dust
    from sgdisc import rt, structure
    from sgdisc.disc import solve_disc
    from sgdisc.grid import SphericalGrid
    from sgdisc.rt import MCConfig

    truth, star = _setup(case)
    tz = np.load(DATA / f"case_{case}" / "temperature.npz")
    prof = solve_disc(truth["mdot_msun_yr"], truth["r_out_au"], mstar=truth["star"]["mass_msun"], preset=truth["preset"])
    th_w = tz["theta_walls"]
    half = SphericalGrid(r_walls=tz["r_walls_au"] * ocd.AU, theta_walls=th_w[:th_w.size // 2 + 1],
                         phi_walls=np.array([0.0, 2 * np.pi]), mirror=True)
    dm = structure.build_disc_model(prof, half, spiral=structure.make_spiral_params(m=int(truth["m"])),
                                    dust=_dust.make_dust_params(n_dust=1))
    rho = np.asarray(dm.rho_dust)
    rho = rho if rho.ndim == 4 else rho[None]
    kabs, ksca, g, lam = dm.dust_opacities()
    opac = [dict(lam_um=lam, kabs=kabs[0], ksca=ksca[0], g=g[0])]
    th = tz["t_r_theta_k"][:, :th_w.size // 2]
    i5 = int(np.argmin(np.abs(tz["r_au"] - radius_au)))
    cells = (-1, -6, -15, -20)  # the midplane cell and 5, 14, 19 cells up
    print(f"case {case}: T at {tz['r_au'][i5]:.1f} au [K], cells " + ", ".join(map(str, cells)) +
          f" (midplane, 5, 14, 19 up); Hyperion: " + ", ".join(f"{th[i5, j]:.0f}" for j in cells))
    for label, mrw, region in (("MRW, region 2 (default)", True, 2.0), ("MRW, cell alone", True, 1.0),
                               ("no MRW", False, 2.0)):
        for n in packets:
            t0 = time.perf_counter()
            T = rt.dust_temperature("mcrt-2d", half, rho=rho, opacities=opac, star=star, t_irr=0.0, n_packets=int(n),
                                    key=jax.random.PRNGKey(0), profile=prof, accretion_heating=False,
                                    config=MCConfig(mrw=mrw, n_streams=2), diffusion=False, mrw_region=region)
            ts = np.asarray(T.temperature)[0].mean(axis=2)
            print(f"  {label:24s} {int(n):>9d} packets: " + ", ".join(
                f"{ts[i5, j]:.0f}" if ts[i5, j] > 0 else "not reached" for j in cells) +
                f"  (killed {T.mc.n_killed}, {time.perf_counter() - t0:.0f} s)", flush=True)


def fill(case: str, n_packets: int) -> None:
    import jax
    import jax.numpy as jnp
    from astropy.io import fits

    from othercode_bias import radial_profile
    from sgdisc import fidelity, rt
    from sgdisc.fit import ThinDiscModel
    from sgdisc.fit_mc import full_model_image
    from sgdisc.rt import thin

    truth, star = _setup(case)
    sky = fits.getdata(DATA / f"case_{case}" / "sky.fits")[0, 0].astype(float)
    pix_h = abs(fits.getheader(DATA / f"case_{case}" / "sky.fits")["CDELT2"]) * 3600.0
    dpc = truth["dpc"]
    model = ThinDiscModel(grid=thin.PixelGrid(npix=86, pixel_arcsec=3 * pix_h, n_sub=3), freq_ghz=truth["freq_ghz"],
                          distance_pc=dpc, preset=truth["preset"], star=star)
    p = {"log_mdot": np.log10(truth["mdot_msun_yr"]), "r_out_au": truth["r_out_au"], "t_irr_k": 0.0, "incl_deg": 0.0,
         "pa_deg": 0.0, "a_max_mm": truth["dust"]["a_max_um"] / 1e3, "dust_to_gas": truth["dust"]["dust_to_gas"],
         "dx_arcsec": 0.0, "dy_arcsec": 0.0, "t_scale": 1.0}
    p = {k: jnp.asarray(v, jnp.float64) for k, v in p.items()}
    edges = np.array([1.5, 3.0, 6.0, 12.0, 24.0])
    ih = radial_profile(sky, pix_h * dpc, edges)
    dt, tau_all = rt.dust_temperature, fidelity.MC_TAU_ALL
    print(f"case {case}: the full model's I(R) / I_Hyperion in " + ", ".join(f"{a:g}-{b:g}" for a, b in
                                                                          zip(edges[:-1], edges[1:])) + " au")
    try:
        for label, tau, kw in (("fill-in at tau > 3 (default)", 3.0, {}), ("fill-in at tau > 30", 30.0, {}),
                               ("fill-in at tau > 300", 300.0, {}), ("no fill-in", None, {}),
                               ("no fill-in, MRW cell alone", None, {"mrw_region": 1.0})):
            fidelity.MC_TAU_ALL = tau if tau is not None else tau_all
            extra = {**kw, **({"diffusion": False} if tau is None else {})}
            rt.dust_temperature = functools.partial(lambda *a, _x=extra, **k: dt(*a, **{**k, **_x}))
            f = full_model_image(model, p, int(truth["m"]), key=jax.random.PRNGKey(3), n_packets=int(n_packets),
                                 accretion_heating=False, want_t_table=False)
            r = radial_profile(f.image, f.pixel_arcsec * dpc, edges) / ih
            print(f"  {label:30s} " + "  ".join(f"{x:.2f}" for x in r), flush=True)
    finally:
        rt.dust_temperature, fidelity.MC_TAU_ALL = dt, tau_all


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="F")
    ap.add_argument("--packets", type=int, nargs="+", default=[300_000, 3_000_000])
    ap.add_argument("--only", choices=("walk", "fill"))
    ap.add_argument("--radius", type=float, default=5.0, help="walk: the radius [au] of the table")
    a = ap.parse_args(argv)
    if a.only in (None, "walk"):
        walk(a.case, a.packets, a.radius)
    if a.only in (None, "fill"):
        fill(a.case, a.packets[0])


if __name__ == "__main__":
    main()
