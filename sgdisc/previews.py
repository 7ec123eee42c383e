"""The preview of ``sgdisc run`` (preview_<freq>GHz.png): the sky model, the observed image with
its 3-sigma contours and the residual map (image minus the axisymmetric model) with the blind
search's verdict, as the paper's figures would look (docs/detect.md)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["contour_levels", "residual_map", "preview"]


def contour_levels(peak, rms):
    """3 sigma multiples: 3, 6, 9 ... sigma (every k-th multiple so that at most 10 levels)."""
    if not (rms > 0 and peak > 3 * rms):
        return []
    n = int(peak / (3 * rms))
    step = max(1, int(math.ceil(n / 10)))
    return [3 * rms * k for k in range(1, n + 1, step)]



def residual_map(obs, sky_null, blind_ex, scene, geom_sky):
    """Image minus the axisymmetric model, for the preview: uv mode, the dirty image of the residual
    visibilities V - V_axi (the blind search's fit); beam mode, the image minus its ring average."""
    fn = blind_ex.get("residual_fn") if blind_ex else None
    if fn is None:
        return None
    if obs.mode == "uv":
        return fn(obs.extras["vis"], obs.image.shape[0])
    return fn(obs.image)


def preview(path, sky, obs, pixel_arcsec, rms, beam, title, residual=None, verdict=None, r_out_arcsec=None):
    """Three panels as the paper's figures would look: the sky model on an asinh stretch (spirals
    visible), the observed image with +-3 sigma_image contours, the residual map (image minus the
    axisymmetric model) with +-3 sigma contours and the blind search's verdict."""
    from matplotlib.figure import Figure  # no pyplot: the caller's matplotlib backend is left alone
    from matplotlib.patches import Ellipse

    npan = 3 if residual is not None else 2
    fig = Figure(figsize=(5.0 * npan, 4.9))
    ax = fig.subplots(1, npan)
    n_sky, n_obs = sky.shape[0], obs.shape[0]
    hs, ho = n_sky * pixel_arcsec / 2, n_obs * pixel_arcsec / 2
    zoom = min(ho, 1.25 * r_out_arcsec) if r_out_arcsec else ho
    img = sky * 1e3
    soft = max(float(np.percentile(img[img > 0], 50)) * 0.1, 1e-30) if np.any(img > 0) else 1.0
    im = ax[0].imshow(np.arcsinh(img / soft), origin="lower", extent=(hs, -hs, -hs, hs), cmap="inferno")
    cb = fig.colorbar(im, ax=ax[0], fraction=0.046)
    cb.set_label(f"asinh(I / {soft:.2g} mJy/pixel)")
    ax[0].set_title("sky model (asinh stretch)", fontsize=9)
    im = ax[1].imshow(obs * 1e3, origin="lower", extent=(ho, -ho, -ho, ho), cmap="inferno")
    fig.colorbar(im, ax=ax[1], fraction=0.046, label="observed [mJy/beam]")
    lev = contour_levels(float(np.max(obs)), rms)
    if lev:
        ax[1].contour(obs * 1e3, levels=np.array(lev) * 1e3, colors="w", linewidths=0.4, origin="lower",
                      extent=(ho, -ho, -ho, ho))
    if rms > 0:
        ax[1].contour(obs * 1e3, levels=[-3 * rms * 1e3], colors="c", linewidths=0.5, linestyles="--",
                      origin="lower", extent=(ho, -ho, -ho, ho))
    ax[1].set_title(f"observed; contours -3σ (cyan), 3σ multiples (σ_image = {rms * 1e6:.3g} µJy/beam)", fontsize=8)
    if residual is not None:
        off = np.ones(residual.shape, bool)
        if r_out_arcsec:
            c = (residual.shape[0] - 1) / 2.0
            yy, xx = np.mgrid[:residual.shape[0], :residual.shape[1]]
            rr = np.hypot(yy - c, xx - c) * pixel_arcsec
            off = (rr > 1.2 * r_out_arcsec) & (rr < 0.45 * residual.shape[0] * pixel_arcsec)
        sr = float(np.std(residual[off])) if off.sum() > 100 else float(np.std(residual))
        vmax = float(np.max(np.abs(residual))) * 1e3 or 1.0
        im = ax[2].imshow(residual * 1e3, origin="lower", extent=(ho, -ho, -ho, ho), cmap="RdBu_r", vmin=-vmax,
                          vmax=vmax)
        fig.colorbar(im, ax=ax[2], fraction=0.046, label="residual [mJy/beam]")
        if sr > 0:
            ax[2].contour(residual * 1e3, levels=[-3 * sr * 1e3, 3 * sr * 1e3], colors=["b", "k"], linewidths=0.5,
                          origin="lower", extent=(ho, -ho, -ho, ho))
        import textwrap

        ax[2].set_title(textwrap.fill(verdict or "", 75) + "\nresidual (image - axisymmetric model), ±3σ "
                        f"(σ = {sr * 1e6:.3g} µJy/beam)", fontsize=7)
    for a in ax:
        a.set_xlabel("ΔRA [arcsec]")
        a.set_ylabel("ΔDec [arcsec]")
        a.set_xlim(zoom, -zoom)
        a.set_ylim(-zoom, zoom)
    for a in ax[1:]:
        a.add_patch(Ellipse((0.8 * zoom, -0.8 * zoom), beam.bmin, beam.bmaj, angle=-beam.bpa, color="c"))
    fig.suptitle(title + ("" if residual is not None or not verdict else f"\nblind search: {verdict}"), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
