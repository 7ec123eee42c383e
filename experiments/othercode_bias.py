"""Where the fit's bias on data sgdisc did not make comes from (issue 16): at the truth, the
other-code image (Hyperion, tests/data/othercode/case_X/sky.fits) beside sgdisc's pieces, one
changed at a time, as azimuthally averaged intensity I(R) and total flux:

  hyperion        the data's sky model (Hyperion's temperatures, Hyperion's ray trace)
  sg_trace_hypT   the data's density (rebuilt as othercode_data.py step inputs does) with
                  Hyperion's T(r, theta) (azimuthal mean, temperature.npz), sgdisc's ray trace:
                  the ray tracers and the azimuthal averaging of T
  sg_mc_datagrid  the same density and grid, sgdisc's Monte Carlo temperature (as the fit's loop
                  runs it: fidelity.mc_config, diffusion fill-in, star only): the two Monte Carlos
  full_truth      the fit's full model at the truth (sgdisc.fit_mc.full_model_image: the fit's
                  tapered profile on sgdisc's own grid): what the loop's fixed point matches
  thin_truth      the fit's thin model at the truth

    python3 experiments/othercode_bias.py [--cases D F C E] [--packets 1000000]

Prints a table of fluxes and I(R) ratios to the data, T ratios (sgdisc MC / Hyperion, mass
weighted per radius), writes experiments/othercode_bias.json and figures/othercode_bias.png.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
DATA = ROOT / "tests" / "data" / "othercode"
OUT = ROOT / "experiments" / "othercode_bias.json"
FIG = ROOT / "figures" / "othercode_bias.png"
AU = 1.495978707e13


def radial_profile(img, pixel_au, r_edges_au):
    """Mean intensity [Jy/au^2] in annuli about the image centre ((n-1)/2, (n-1)/2)."""
    n = img.shape[0]
    y, x = np.indices(img.shape)
    r = np.hypot(x - (n - 1) / 2, y - (n - 1) / 2) * pixel_au
    s, _ = np.histogram(r, r_edges_au, weights=img)
    c, _ = np.histogram(r, r_edges_au)
    return np.where(c > 0, s / np.maximum(c, 1), np.nan) / pixel_au**2


def arm_contrast(img, pixel_au, r_edges_au, m):
    """|sum I e^{-i m phi}| / sum I in annuli: the m-armed spiral's relative amplitude vs R."""
    n = img.shape[0]
    y, x = np.indices(img.shape)
    dx, dy = x - (n - 1) / 2, y - (n - 1) / 2
    r = np.hypot(dx, dy) * pixel_au
    e = np.exp(-1j * m * np.arctan2(dy, dx))
    re_, _ = np.histogram(r, r_edges_au, weights=(img * e).real)
    im_, _ = np.histogram(r, r_edges_au, weights=(img * e).imag)
    s, _ = np.histogram(r, r_edges_au, weights=img)
    return np.hypot(re_, im_) / np.where(s > 0, s, np.nan)


def run_case(case: str, packets: int, key_seed: int = 0) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from astropy.io import fits

    import othercode_data as ocd
    from sgdisc import constants as const
    from sgdisc import dust as _dust
    from sgdisc import fidelity, rt, structure
    from sgdisc.disc import solve_disc
    from sgdisc.fit import ThinDiscModel
    from sgdisc.fit_mc import full_model_image, thin_reference_image
    from sgdisc.grid import SphericalGrid
    from sgdisc.rt import thin

    truth = json.loads((DATA / f"case_{case}" / "truth.json").read_text())
    tz = np.load(DATA / f"case_{case}" / "temperature.npz")
    sky = fits.getdata(DATA / f"case_{case}" / "sky.fits")[0, 0].astype(float)
    hdr = fits.getheader(DATA / f"case_{case}" / "sky.fits")
    dpc, f_ghz, m = truth["dpc"], truth["freq_ghz"], int(truth["m"])
    pix_arcsec = abs(hdr["CDELT2"]) * 3600.0
    pix_au = pix_arcsec * dpc
    star_d = truth["star"]
    star = rt.Star(star_d["radius_rsun"] * const.R_SUN, star_d["teff_k"], star_d["mass_msun"] * const.M_SUN)
    c = ocd.CASES[case]
    preset = truth["preset"]
    out = {"case": case, "preset": preset, "pixel_au": pix_au}

    # the data's density, as step inputs builds it (same grid walls as temperature.npz)
    prof = solve_disc(c["mdot_msun_yr"], c["r_out_au"], mstar=star_d["mass_msun"], preset=preset)
    r_w = tz["r_walls_au"] * AU
    th_w = tz["theta_walls"]
    n_phi = 12 * m
    grid = SphericalGrid(r_walls=r_w, theta_walls=th_w, phi_walls=np.linspace(0, 2 * np.pi, n_phi + 1), mirror=False)
    dustp = _dust.make_dust_params(n_dust=1)
    dm = structure.build_disc_model(prof, grid, spiral=structure.make_spiral_params(m=m), dust=dustp)
    rho = np.asarray(dm.rho_dust)
    rho = rho if rho.ndim == 4 else rho[None]
    rho_rt = rho[0].mean(axis=2)
    out["density_check_max_rel"] = float(np.nanmax(np.abs(rho_rt - tz["rho_dust_r_theta"]) /
                                                   np.maximum(tz["rho_dust_r_theta"], 1e-300) * (tz["rho_dust_r_theta"] > 0)))
    kabs, ksca, g, lam = dm.dust_opacities()
    opac = [dict(lam_um=lam, kabs=kabs[0], ksca=ksca[0], g=g[0])]
    cam = rt.make_camera(grid, sky.shape[0], pixel_arcsec=pix_arcsec, distance_pc=dpc, incl_deg=0.0, pa_deg=0.0)
    T_h = np.broadcast_to(tz["t_r_theta_k"][:, :, None], rho[0].shape)[None]
    img_hT = np.asarray(rt.render_image(cam, rho, np.ascontiguousarray(T_h), opac, freq_ghz=[f_ghz]))[0]

    t0 = time.perf_counter()
    T = rt.dust_temperature("mcrt-2d", grid, rho=rho, opacities=opac, star=star, t_irr=0.0, n_packets=int(packets),
                            key=jax.random.PRNGKey(key_seed), profile=prof, accretion_heating=False,
                            rho_gas=np.asarray(dm.rho_gas), config=fidelity.mc_config(), diffusion=True,
                            tau_all=fidelity.MC_TAU_ALL)
    t_mc = time.perf_counter() - t0
    T_s = np.asarray(T.temperature)
    T_s = T_s if T_s.ndim == 4 else T_s[None]
    img_sT = np.asarray(rt.render_image(cam, rho, T_s, opac, freq_ghz=[f_ghz]))[0]
    # T ratio, mass weighted over theta and phi per radius, and at the midplane
    w = rho[0].sum(axis=2)
    ts = (T_s[0] * rho[0]).sum(axis=2) / np.maximum(w, 1e-300)
    th = tz["t_r_theta_k"]
    wr = w.sum(axis=1)
    t_ratio_col = (ts * w).sum(axis=1) / np.maximum((th * w).sum(axis=1), 1e-300)
    nmid = th.shape[1] // 2
    t_ratio_mid = 0.5 * (ts[:, nmid - 1] + ts[:, nmid]) / np.maximum(0.5 * (th[:, nmid - 1] + th[:, nmid]), 1e-300)

    # the fit's full and thin models at the truth, on a reference grid of the data's pixel
    oversample = 3
    npix_model = int(np.ceil(sky.shape[0] / oversample))
    model = ThinDiscModel(grid=thin.PixelGrid(npix=npix_model, pixel_arcsec=pix_arcsec * oversample, n_sub=3),
                          freq_ghz=f_ghz, distance_pc=dpc, mstar_msun=star_d["mass_msun"], preset=preset, star=star,
                          spiral_a_au=truth["spiral"]["a_au"], spiral_b=truth["spiral"]["b"])
    p = {"log_mdot": np.log10(c["mdot_msun_yr"]), "r_out_au": c["r_out_au"], "t_irr_k": 0.0, "incl_deg": 0.0,
         "pa_deg": 0.0, "a_max_mm": truth["dust"]["a_max_um"] / 1e3, "dust_to_gas": truth["dust"]["dust_to_gas"],
         "dx_arcsec": 0.0, "dy_arcsec": 0.0, "t_scale": 1.0}
    p = {k: jnp.asarray(v, jnp.float64) for k, v in p.items()}
    t1 = time.perf_counter()
    full = full_model_image(model, p, m, key=jax.random.PRNGKey(key_seed + 1), n_packets=int(packets),
                            accretion_heating=False, oversample=oversample, want_t_table=False)
    t_full = time.perf_counter() - t1
    img_thin = thin_reference_image(model, p, m, oversample)

    r_edges = np.concatenate([[0.0], np.geomspace(1.5, 1.2 * c["r_out_au"], 28)])
    r_mid = np.sqrt(np.maximum(r_edges[1:] * r_edges[:-1], 0.5 * r_edges[1] ** 2))
    profs = {"hyperion": radial_profile(sky, pix_au, r_edges),
             "sg_trace_hypT": radial_profile(img_hT, pix_au, r_edges),
             "sg_mc_datagrid": radial_profile(img_sT, pix_au, r_edges),
             "full_truth": radial_profile(full.image, full.pixel_arcsec * dpc, r_edges),
             "thin_truth": radial_profile(img_thin, full.pixel_arcsec * dpc, r_edges)}
    arms = {"hyperion": arm_contrast(sky, pix_au, r_edges, m),
            "sg_trace_hypT": arm_contrast(img_hT, pix_au, r_edges, m),
            "sg_mc_datagrid": arm_contrast(img_sT, pix_au, r_edges, m),
            "full_truth": arm_contrast(full.image, full.pixel_arcsec * dpc, r_edges, m),
            "thin_truth": arm_contrast(img_thin, full.pixel_arcsec * dpc, r_edges, m)}
    fluxes = {"hyperion": float(sky.sum()), "sg_trace_hypT": float(img_hT.sum()), "sg_mc_datagrid": float(img_sT.sum()),
              "full_truth": float(full.image.sum()), "thin_truth": float(img_thin.sum())}
    # mass of dust in the two densities (the fit's tapered profile vs the data's)
    out.update(r_au=r_mid.tolist(), profiles={k: v.tolist() for k, v in profs.items()},
               arm_contrast={k: v.tolist() for k, v in arms.items()}, flux_jy=fluxes,
               t_ratio_column=t_ratio_col.tolist(), t_ratio_midplane=t_ratio_mid.tolist(), t_r_au=tz["r_au"].tolist(),
               mc_seconds=t_mc, full_seconds=t_full, packets=int(packets),
               disc_mass_data_msun=float(np.sum(rho[0] * np.asarray(grid.volumes))) / const.M_SUN)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=["D", "F", "C", "E"])
    ap.add_argument("--packets", type=int, default=1_000_000)
    a = ap.parse_args(argv)
    res = json.loads(OUT.read_text()) if OUT.exists() else {}
    for case in a.cases:
        r = run_case(case, a.packets)
        res[case] = r
        f = r["flux_jy"]
        print(f"case {case} ({r['preset']}): flux [Jy] " + ", ".join(f"{k} {v:.4f}" for k, v in f.items()) +
              f"; density check {r['density_check_max_rel']:.2e}; MC {r['mc_seconds']:.0f} s, full {r['full_seconds']:.0f} s")
        R = np.array(r["r_au"])
        print(f"  {'R [au]':>7} " + " ".join(f"{k:>15}" for k in r["profiles"] if k != "hyperion") + "   (I / I_hyperion)")
        ih = np.array(r["profiles"]["hyperion"])
        for i in range(0, len(R), 2):
            print(f"  {R[i]:7.2f} " + " ".join(f"{np.array(v)[i] / ih[i]:15.3f}" for k, v in r["profiles"].items()
                                               if k != "hyperion"))
        print(f"  {'R [au]':>7} " + " ".join(f"{k:>15}" for k in r["arm_contrast"]) + "   (m-mode |I_m|/I_0)")
        for i in range(0, len(R), 2):
            print(f"  {R[i]:7.2f} " + " ".join(f"{np.array(v)[i]:15.3f}" for v in r["arm_contrast"].values()))
        tr = np.array(r["t_r_au"])
        tc, tm = np.array(r["t_ratio_column"]), np.array(r["t_ratio_midplane"])
        for rr in (2, 5, 10, 20, 40, 60):
            i = int(np.argmin(np.abs(tr - rr)))
            print(f"  T_sgdisc/T_hyperion at {tr[i]:5.1f} au: column {tc[i]:.3f}, midplane {tm[i]:.3f}")
        OUT.write_text(json.dumps(res, indent=1))
    plot(res)


def plot(res):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = sorted(res)
    fig, axes = plt.subplots(2, len(cases), figsize=(3.6 * len(cases), 6.4), squeeze=False, sharex=True)
    for j, case in enumerate(cases):
        r = res[case]
        R = np.array(r["r_au"])
        ih = np.array(r["profiles"]["hyperion"])
        ax = axes[0, j]
        for k, v in r["profiles"].items():
            if k != "hyperion":
                ax.semilogx(R, np.array(v) / ih, label=k)
        ax.axhline(1, color="k", lw=0.6)
        ax.set_ylim(0.5, 1.5)
        ax.set_title(f"case {case} ({r['preset']})")
        ax.set_ylabel("I(R) / I_Hyperion(R) (truth)")
        ax = axes[1, j]
        ax.semilogx(r["t_r_au"], r["t_ratio_column"], label="mass-weighted column")
        ax.semilogx(r["t_r_au"], r["t_ratio_midplane"], label="midplane")
        ax.axhline(1, color="k", lw=0.6)
        ax.set_yscale("log")
        ax.set_ylim(0.5, 4.0)
        ax.set_xlabel("R [au]")
        ax.set_ylabel("T_sgdisc MC / T_Hyperion\n(on Hyperion's grid)")
    axes[0, 0].legend(fontsize=7)
    axes[1, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(FIG, dpi=110)
    print(f"wrote {OUT} and {FIG}")


if __name__ == "__main__":
    main()
