"""``sgdisc observe``: observe a FITS sky model (Jy/pixel) with ALMA and write a Jy/beam FITS."""

from __future__ import annotations

import json
import sys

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
    p.add_argument("--seed", type=int, default=0, help="noise seed (0)")
    p.add_argument("--out", required=True, metavar="OBS.fits", help="output image (Jy/beam)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)
    return p


def _trx(s):
    try:
        return float(s)
    except ValueError:
        return s


def run(args) -> int:
    import jax

    from .fits import read_sky_model, write_observation
    from .scene import Scene, SkyModel
    from .simulate import observe

    sky = read_sky_model(args.model, freq_ghz=args.freq)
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
    scene = Scene(freq_ghz=freq, bandwidth_ghz=args.bandwidth, array=args.array, time_s=args.time,
                  integration_s=args.integration, pwv_mm=args.pwv, dec_deg=dec, ha_center_h=args.ha,
                  weighting=args.weighting, mode=args.mode, trx=_trx(args.trx), band=args.band, beam=beam,
                  auto_tolerance=args.tolerance)
    obs = observe(sky, scene, jax.random.PRNGKey(args.seed))
    write_observation(args.out, obs)
    summary = obs.summary()
    summary["output"] = args.out
    if args.json:
        json.dump(summary, sys.stdout, indent=1, default=float)
        sys.stdout.write("\n")
    else:
        print(f"{obs.mode} mode ({obs.mode_reason}); beam {obs.beam.bmaj:.4f}\" x {obs.beam.bmin:.4f}\" "
              f"PA {obs.beam.bpa:.1f} deg; RMS {obs.rms_jy_beam * 1e6:.2f} uJy/beam; sigma_vis "
              f"{obs.sigma_vis_jy * 1e3:.3f} mJy; flux {obs.flux_recovered_jy * 1e3:.3f} of "
              f"{obs.flux_model_jy * 1e3:.3f} mJy -> {args.out}")
    return 0
