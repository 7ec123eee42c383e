"""``sgdisc observe``: observe a FITS sky model (Jy/pixel) with ALMA and write a Jy/beam FITS."""

from __future__ import annotations

import json
import sys

from .common import add_json

__all__ = ["add_parser", "run"]


def add_parser(subparsers):
    p = subparsers.add_parser(
        "observe",
        help="synthetic ALMA observation of a FITS sky model",
        description="Observe a sky model (FITS, Jy/pixel) with an ALMA configuration: beam mode "
        "(Gaussian beam + correlated noise) or interferometer mode (uv tracks, NUFFT, CLEAN).",
    )
    p.add_argument("model", metavar="MODEL.fits", help="sky model in Jy/pixel (RA---SIN/DEC--SIN axes)")
    p.add_argument("--array", default="C40-8", help="configuration: C40-1..C40-9, C43-1..C43-10, alma.cycleN.M")
    p.add_argument("--freq", type=float, default=None, help="frequency [GHz] (default: the model's)")
    p.add_argument("--bandwidth", type=float, default=7.5, help="continuum bandwidth [GHz] (7.5)")
    p.add_argument("--time", type=float, default=3600.0, help="on-source time [s] (3600)")
    p.add_argument("--integration", type=float, default=10.0, help="integration time [s] (10)")
    p.add_argument("--pwv", type=float, default=1.262, help="precipitable water vapour [mm] (1.262)")
    p.add_argument("--dec", type=float, default=None, help="source declination [deg] (default: the model's CRVAL2)")
    p.add_argument("--ha", type=float, default=0.0, help="hour angle of the track centre [h] (0 = transit)")
    p.add_argument("--weighting", default="natural", help="natural | briggs:R | uniform (natural)")
    p.add_argument("--mode", default="auto", choices=("beam", "uv", "auto"), help="observation mode (auto)")
    p.add_argument("--trx", default="casa6.7", help="receiver temperatures: casa6.7 | casa4 | value in K")
    p.add_argument("--band", type=int, default=None, help="ALMA band to check the frequency against")
    p.add_argument("--beam", default=None, help="fixed beam for beam mode: BMAJ,BMIN[,BPA] (arcsec, deg)")
    p.add_argument("--tolerance", type=float, default=0.1, help="flux accuracy asked of beam mode in auto (0.1)")
    g = p.add_argument_group("imaging (uv mode, as tclean)")
    g.add_argument("--imsize", type=int, default=None, help="image size [pixels] (default: twice the model's)")
    g.add_argument("--cell", type=float, default=None, help="image pixel [arcsec] (default: the model's)")
    g.add_argument("--threshold", type=float, default=3.0,
                   help="CLEAN threshold in units of the thermal RMS, >= 1 (3)")
    g.add_argument("--niter", type=int, default=100000, help="CLEAN iteration guard over all cycles (100000)")
    g.add_argument("--gain", type=float, default=0.1, help="CLEAN loop gain (0.1)")
    g.add_argument("--mask", type=float, default=None,
                   help="clean mask radius [arcsec] (default: 1.2 x the 99%%-flux radius + one beam)")
    g.add_argument("--deconvolver", default="hogbom", choices=("hogbom", "multiscale"), help="(hogbom)")
    g.add_argument("--scales", default="0,1,3", help="multiscale scales, comma-separated (0,1,3)")
    g.add_argument("--scales-unit", default="beam", choices=("beam", "pixel"),
                   help="unit of --scales: beam FWHMs or pixels as tclean (beam)")
    g.add_argument("--smallscalebias", type=float, default=0.0, help="tclean's multiscale scale bias (0)")
    g.add_argument("--cyclefactor", type=float, default=1.0, help="tclean's cyclefactor (1)")
    p.add_argument("--seed", type=int, default=0, help="noise seed (0)")
    p.add_argument("--out", required=True, metavar="OBS.fits", help="output image (Jy/beam)")
    p.add_argument("--vis-out", default=None, metavar="VIS.uvfits",
                   help="also write the visibilities (uv mode): .uvfits (random-groups UVFITS), .ms (Measurement "
                        "Set; needs python-casacore) or .npz")
    add_json(p, "print the summary as JSON")
    p.set_defaults(func=run)
    return p


def write_visibilities(path, obs, frame=("FK5", 2000.0)) -> str:
    """``--vis-out``: the observation's visibilities as UVFITS (``sgdisc.observe.uvfits``), for a
    ``.ms`` name as a Measurement Set (``sgdisc.observe.ms``, replaced if it exists) or, for a
    ``.npz`` name, as ``sgdisc.fit.write_vis_data`` writes them; returns the path. UVFITS implies
    FK5 J2000 (EQUINOX 2000), so a phase centre in another ``frame`` (RADESYS, EQUINOX of the
    model) is converted to it (``sgdisc.observe.fits.to_fk5_j2000``)."""
    if obs.mode != "uv":
        raise ValueError(f"--vis-out: the observation ran in {obs.mode} mode, which has no visibilities; "
                         "pass --mode uv")
    if str(path).lower().endswith(".npz"):
        from ..fit import vis_data_from_observation, write_vis_data

        write_vis_data(path, vis_data_from_observation(obs))
    else:  # UVFITS, or a Measurement Set for a .ms name: one UVTable, its phase centre in FK5 J2000
        import dataclasses

        from ..observe.fits import to_fk5_j2000
        from ..observe.uvfits import from_observation, write_uvfits

        t = from_observation(obs)
        ra, dec = to_fk5_j2000(t.ra_deg, t.dec_deg, *frame)
        if (ra, dec) != (t.ra_deg, t.dec_deg):
            t = dataclasses.replace(t, ra_deg=ra, dec_deg=dec)
        if str(path).rstrip("/").lower().endswith(".ms"):
            from ..observe.ms import write_ms

            write_ms(path, t, overwrite=True)
        else:
            write_uvfits(path, t)
    return str(path)


def _trx(s):
    try:
        return float(s)
    except ValueError:
        return s


def run(args) -> int:
    import jax

    from ..observe.fits import read_sky_frame, read_sky_model, write_observation
    from ..observe.scene import Scene, SkyModel
    from ..observe.simulate import observe

    if args.vis_out and args.mode == "beam":
        raise ValueError("--vis-out: beam mode has no visibilities; pass --mode uv (or auto)")
    sky = read_sky_model(args.model, freq_ghz=args.freq)
    frame = read_sky_frame(args.model)  # kept in the output header (RADESYS, EQUINOX)
    freq = sky.freq_ghz if args.freq is None else args.freq
    if args.freq is not None and abs(args.freq - sky.freq_ghz) > 1e-6 * args.freq:
        raise ValueError(f"--freq {args.freq:g} GHz differs from the model's frequency {sky.freq_ghz:g} GHz")
    dec = sky.dec_deg if args.dec is None else args.dec
    sky = SkyModel(sky.image, sky.pixel_arcsec, freq, ra_deg=sky.ra_deg, dec_deg=dec)
    beam = None
    if args.beam:
        try:
            beam = tuple(float(x) for x in args.beam.split(","))
        except ValueError:
            raise ValueError(f"--beam must be BMAJ,BMIN[,BPA], got {args.beam!r}") from None
    try:
        scales = tuple(float(x) for x in str(args.scales).split(","))
    except ValueError:
        raise ValueError(f"scales: --scales must be comma-separated numbers, got {args.scales!r}") from None
    scene = Scene(freq_ghz=freq, bandwidth_ghz=args.bandwidth, array=args.array, time_s=args.time,
                  integration_s=args.integration, pwv_mm=args.pwv, dec_deg=dec, ha_center_h=args.ha,
                  weighting=args.weighting, mode=args.mode, trx=_trx(args.trx), band=args.band, beam=beam,
                  auto_tolerance=args.tolerance, imsize=args.imsize, cell_arcsec=args.cell,
                  clean_threshold_rms=args.threshold, clean_niter=args.niter, clean_gain=args.gain,
                  clean_mask_arcsec=args.mask, deconvolver=args.deconvolver, scales=scales,
                  scales_unit=args.scales_unit, smallscalebias=args.smallscalebias, cyclefactor=args.cyclefactor)
    obs = observe(sky, scene, jax.random.PRNGKey(args.seed))
    write_observation(args.out, obs, radesys=frame[0], equinox=frame[1])
    summary = obs.summary()
    summary["output"] = args.out
    if args.vis_out:
        summary["vis_output"] = write_visibilities(args.vis_out, obs, frame)
    if args.json:
        json.dump(summary, sys.stdout, indent=1, default=float)
        sys.stdout.write("\n")
    else:
        print(f"{obs.mode} mode ({obs.mode_reason}); beam {obs.beam.bmaj:.4f}\" x {obs.beam.bmin:.4f}\" "
              f"PA {obs.beam.bpa:.1f} deg; RMS {obs.rms_jy_beam * 1e6:.2f} uJy/beam; sigma_vis "
              f"{obs.sigma_vis_jy * 1e3:.3f} mJy; flux {obs.flux_recovered_jy * 1e3:.3f} of "
              f"{obs.flux_model_jy * 1e3:.3f} mJy -> {args.out}")
        c = obs.extras.get("clean")
        if c is not None:
            print(f"CLEAN ({c['deconvolver']}): {c['iterations']} components, {c['n_major_cycles']} major cycles, "
                  f"stop: {c['stop_reason']}; residual RMS in/outside the mask "
                  f"{c['residual_rms_in_mask_jy_beam'] * 1e6:.3g}/{c['residual_rms_outside_mask_jy_beam'] * 1e6:.3g} "
                  f"uJy/beam; sigma_image {obs.extras['sigma_image_jy_beam'] * 1e6:.3g} uJy/beam")
    return 0
