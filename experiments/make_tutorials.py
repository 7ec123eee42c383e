"""Write the tutorial notebooks in docs/tutorials/ (unexecuted; tests/test_notebooks.py executes them).

    python3 experiments/make_tutorials.py

01_disc_and_spirals.ipynb: the Q = 2 disc, its fragmentation boundary and its spiral surface density.
02_alma_image_and_detectability.ipynb: disc -> structure -> temperatures -> ray-traced images at
220 and 680 GHz -> ALMA observation (beam and uv mode, radiometer noise) -> detectability, then the
same scene in one call (sgdisc.pipeline.run).
03_a_fit.ipynb: a gradient-based fit (sgdisc.fit) of the thin-disc model to a beam-mode observation of
a 3D ray-traced disc: recovered parameters against the truth, Laplace errors, chi^2, residuals.
04_frank_residuals.ipynb: frank (Jennings et al. 2020) on the UVFITS visibilities of a `sgdisc run`
uv-mode observation: the axisymmetric profile against the truth and sgdisc.blind's fit, and the
residual visibilities imaged (the spirals).

    python3 experiments/make_tutorials.py --figures

also executes 04_frank_residuals.ipynb and writes its figures, figures/tutorial_frank_profile.png and
figures/tutorial_frank_residual.png (docs/figures is a link to figures/).
"""

import os
import sys

import nbformat as nbf

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "..", "docs", "tutorials")


def disc_and_spirals():
    nb = nbf.v4.new_notebook()
    md, code = nbf.v4.new_markdown_cell, nbf.v4.new_code_cell
    nb.cells = [
        md("# A self-gravitating disc and its spirals\n\n"
           "The steady Q = 2 disc of Hall et al. (2016) for a 1 M☉ star, R = 100 au, and the spiral "
           "structure its gravitoturbulence drives. Units at the API: M☉/yr, au, M☉, K; fields are cgs."),
        code("import numpy as np\nimport matplotlib.pyplot as plt\n"
             "import sgdisc\nfrom sgdisc import constants as c, structure"),
        md("## The disc\n`solve_disc` broadcasts its parameters: here three accretion rates at once."),
        code("mdots = np.array([5e-8, 1e-7, 2.8e-7])\n"
             "prof = sgdisc.solve_disc(mdots, 100.0)\n"
             "q = np.asarray(sgdisc.mass_ratio(prof))\n"
             "for m, qq, f in zip(mdots, q, np.asarray(sgdisc.fragments(prof))):\n"
             "    print(f'Mdot = {m:.2g} Msun/yr: q = {qq:.3f}, fragments: {bool(f)}')\n"
             "mdot_max, status = sgdisc.max_mdot(100.0)\n"
             "print('fragmentation boundary Mdot_max(100 au) =', float(mdot_max))\n"
             "assert np.all(np.diff(q) > 0) and float(mdot_max) > mdots[-1]"),
        code("fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))\n"
             "for k, m in enumerate(mdots):\n"
             "    r = np.asarray(prof.r[k]) / c.AU\n"
             "    ax[0].loglog(r, np.asarray(prof.sigma[k]), label=f'{m:.2g}')\n"
             "    ax[1].loglog(r, np.asarray(prof.alpha_grav[k]))\n"
             "ax[0].set(xlabel='r [au]', ylabel='Σ [g cm⁻²]'); ax[0].legend(title='Ṁ [M☉/yr]')\n"
             "ax[1].set(xlabel='r [au]', ylabel='α_grav'); ax[1].axhline(0.1, ls=':', c='k')\n"
             "fig.tight_layout()"),
        md("## Irradiation erases the spirals\nThe spiral amplitude is α_grav^½ (Cossins et al. 2009)."),
        code("for t_irr in (0.0, 10.0, 30.0):\n"
             "    p = sgdisc.solve_disc(2.8e-7, 100.0, t_irr=t_irr)\n"
             "    print(f'T_irr = {t_irr:4.0f} K: max spiral amplitude {float(sgdisc.spiral_amplitude(p).max()):.3f}')"),
        md("## The spiral surface density\nΣ(r, φ) = Σ(r)[1 + A(r) cos(m(θ_sp − φ))], maxima on "
           "θ_sp = ln(r/a)/b (see the conventions page for the sign)."),
        code("one = sgdisc.solve_disc(2.8e-7, 100.0)\n"
             "x = np.linspace(-110, 110, 301) * c.AU\n"
             "X, Y = np.meshgrid(x, x)\n"
             "sig = np.asarray(structure.surface_density_map(one, X, Y, structure.make_spiral_params(m=10)))\n"
             "plt.figure(figsize=(4.5, 4))\n"
             "plt.pcolormesh(x / c.AU, x / c.AU, np.log10(np.where(sig > 0, sig, np.nan)), shading='auto')\n"
             "plt.colorbar(label='log10 Σ [g cm⁻²]'); plt.xlabel('x [au]'); plt.ylabel('y [au]')\n"
             "# the azimuthal mean of the perturbed Σ is the 1D Σ\n"
             "R = 60 * c.AU; phi = np.linspace(0, 2 * np.pi, 4096, endpoint=False)\n"
             "ring = np.asarray(structure.surface_density_map(one, R * np.cos(phi), R * np.sin(phi)))\n"
             "sig1d = np.interp(R, np.asarray(one.r), np.asarray(one.sigma))\n"
             "print('ring mean / 1D Sigma =', ring.mean() / sig1d)\n"
             "assert abs(ring.mean() / sig1d - 1) < 1e-3"),
    ]
    return nb


def alma_image_and_detectability():
    nb = nbf.v4.new_notebook()
    md, code = nbf.v4.new_markdown_cell, nbf.v4.new_code_cell
    nb.cells = [
        md("""# An ALMA image of a self-gravitating disc, and whether its spirals are detectable

The whole chain, one stage at a time: the steady Q = 2 disc → its 3D gas and dust structure →
dust temperatures → ray-traced sky images at 220 and 680 GHz → a synthetic ALMA observation (fast
*beam* mode and faithful *uv* mode) with radiometer noise → the detectability numbers. At the end
the same scene runs in one call, `sgdisc.pipeline.run` (what `sgdisc run` does).

**The scene is shrunk so that this notebook runs in about a minute on a 2-core laptop** (the test
suite executes it): a compact disc (R_out = 50 au) at 50 pc, observed with the compact
configuration C40-5 for 30 min, a 96 × 96-pixel sky image, a coarse grid (`beam_au = 10`:
cells ≤ 3.3 au at the edge), one dust-size bin (exact for well-mixed dust at one temperature, see the detect page) and the
semi-analytic temperatures. The paper's scene (R = 100 au at 140 pc, C40-8 for 1 h, 576² pixels)
is `sgdisc run` with no arguments (timings on the *Detectability* page)."""),
        code("""import json, os, tempfile
import numpy as np
import jax
import matplotlib.pyplot as plt
import sgdisc
from sgdisc import constants as c, structure, dust, rt, detect, observe, pipeline
from matplotlib.colors import LogNorm
from sgdisc.observe import Scene, SkyModel"""),
        md("""## 1. The disc

A 1 M☉ star fed at Ṁ = 2.8 × 10⁻⁷ M☉/yr out to 50 au (the `physical` preset of the disc solver).
`q` is the disc-to-star mass ratio; the disc fragments where gravitoturbulence would have to carry
α_grav > 0.1 (Gammie 2001), and `max_mdot` is the largest Ṁ a 50 au disc carries without
fragmenting. The spiral amplitude δΣ/Σ = α_grav^½ (Cossins et al. 2009) is what the telescope has to
pick up."""),
        code("""MDOT, R_OUT, M_ARMS = 2.8e-7, 50.0, 6          # Msun/yr, au, number of arms
prof = sgdisc.solve_disc(MDOT, R_OUT)
q = float(sgdisc.mass_ratio(prof))
mdot_max, _ = sgdisc.max_mdot(R_OUT)
amp = np.asarray(sgdisc.spiral_amplitude(prof))
print(f"q = M_disc/M* = {q:.3f}; fragments: {bool(sgdisc.fragments(prof))}; "
      f"Mdot_max({R_OUT:g} au) = {float(mdot_max):.3g} Msun/yr")
r_au = np.asarray(prof.r) / c.AU
print(f"spiral amplitude alpha_grav^1/2: largest {amp.max():.3f} at r = {r_au[amp.argmax()]:.0f} au, "
      f"{np.interp(10.0, r_au, amp):.3f} at 10 au")
assert not bool(sgdisc.fragments(prof)) and float(mdot_max) > MDOT"""),
        md("""## 2. The 3D structure and the dust

`build_disc_model` puts the profile on a spherical grid (chosen from the disc: cells per scale
height, per arm and per beam): gas density ρ(r, θ, φ) with the logarithmic spirals of Hall et al.
(2016) Eq. 9 (here m = 6 arms), and dust, 1 % of the gas by mass, well mixed, with MRN sizes from
0.1 µm to 2 mm (Mie opacities). The grid's gas mass is checked against ∫2πRΣ dR."""),
        code("""spiral = structure.make_spiral_params(m=M_ARMS)
dustp = dust.make_dust_params(a_max=2000.0, n_dust=1, mode="mixed")       # a_max in um; 1 size bin
model = structure.build_disc_model(prof, spiral=spiral, dust=dustp, beam_au=10.0)
print("grid (n_r, n_theta, n_phi):", model.grid.shape, "=", model.grid.volumes.size, "cells")
print(f"gas mass on the grid / analytic - 1 = {model.info['mass_gas_rel_error']:.1e}")
print(f"dust mass / gas mass = {float(model.grid.mass(model.rho_dust.sum(0)) / model.grid.mass(model.rho_gas)):.4f}")
assert abs(model.info["mass_gas_rel_error"]) < 2e-3"""),
        md("""## 3. Dust temperatures

`semi-analytic` (the default of `sgdisc run`): vertically isothermal, T(R) from two heating
sources whose contributions to the midplane T⁴ add — the disc's own gravitoturbulent accretion
(the disc solver's midplane temperature, T_acc; T_irr = 0 here) and, when a `star` is given, the
passive heating of an optically thick flared disc by starlight grazing its surface
(T_*⁴ = ¼ φ(R) (R*/R)² T_eff⁴, Chiang & Goldreich 1997): T⁴ = T_acc⁴ + T_*⁴. Without the star
(`star=None`) it is the accretion-heated disc of Hall et al. (2016). `mcrt-2d`/`mcrt-3d` run a
Monte Carlo with the star instead (much slower). In the plot below, the dip of the star-heated
temperature at a few tens of au is where the disc's scale height H_sg/R stops flaring: the surface
there is in the shadow of the disc inside it and only the finite size of the star (the 0.4 R*/R
term of the grazing angle) heats it. It shows as a darker ring in the images."""),
        code("""star = rt.Star(2.325 * c.R_SUN, 4350.0, c.M_SUN)        # Hall et al. (2016): 2.325 Rsun, 4350 K
T = np.asarray(rt.dust_temperature("semi-analytic", model.grid, rho=model.rho_dust, profile=prof, star=star).temperature)
T_acc = np.asarray(rt.dust_temperature("semi-analytic", model.grid, rho=model.rho_dust, profile=prof).temperature)
r_cells = np.asarray(model.grid.r_centres) / c.AU
j_mid = int(np.argmin(np.abs(np.asarray(model.grid.theta_centres) - np.pi / 2)))   # cell next to the midplane
print(f"T from {T.min():.1f} K to {T.max():.1f} K (accretion only: {T_acc.min():.1f} to {T_acc.max():.1f} K)")
r_prof, T_prof = np.asarray(prof.r) / c.AU, np.asarray(prof.temperature)
plt.figure(figsize=(4.5, 3.2))
plt.loglog(r_prof, T_prof, "k-", label="disc solver T_mid(r) (accretion)")
plt.loglog(r_cells, T_acc[0, :, j_mid, 0], "o", ms=3, mfc="none", label="grid, accretion only")
plt.loglog(r_cells, T[0, :, j_mid, 0], "o", ms=3, label="grid, accretion + star")
plt.xlabel("r [au]"); plt.ylabel("T [K]"); plt.legend(fontsize=8); plt.tight_layout()
# the grid carries the solver's temperature: cells next to the midplane against the profile
inside = (r_cells > 2) & (r_cells < 0.9 * R_OUT)
dev = T_acc[0, inside, j_mid, 0] / np.exp(np.interp(np.log(r_cells[inside]), np.log(r_prof), np.log(T_prof))) - 1
print(f"grid midplane T_acc / solver T - 1: max |dev| = {np.abs(dev).max():.1e}")
for r0 in (10.0, 45.0):
    k = int(np.argmin(np.abs(r_cells - r0)))
    print(f"midplane T at {r_cells[k]:.0f} au: {T[0, k, j_mid, 0]:.1f} K with the star, {T_acc[0, k, j_mid, 0]:.1f} K accretion only")
assert np.abs(dev).max() < 1e-3 and np.all(T >= T_acc - 1e-9)"""),
        md("""## 4. Ray-traced sky images at 220 and 680 GHz

`rt.make_camera` traces rays through the grid once (with sub-pixel refinement where cells are
smaller than a pixel); `rt.render_image` integrates the formal solution
I_ν = ∫ B_ν(T) e^{−τ} dτ along each ray at any number of frequencies (absorption only). Images are
in **Jy/pixel**, [Dec, RA] with RA increasing to the left (see *Conventions*). Here the field is
2.3 × R_out / d across, 96² pixels (24 mas, about a tenth of the 220 GHz beam)."""),
        code("""D_PC, NPIX = 50.0, 96
FREQS = [220.0, 680.0]
PIX = 2 * 1.15 * R_OUT / D_PC / NPIX                     # arcsec per pixel (1 au at 1 pc = 1 arcsec)
kabs, ksca, g, lam = model.dust_opacities()
opac = [dict(lam_um=lam, kabs=kabs[i], ksca=ksca[i], g=g[i]) for i in range(kabs.shape[0])]
cam = rt.make_camera(model.grid, NPIX, pixel_arcsec=PIX, distance_pc=D_PC)
imgs = np.asarray(rt.render_image(cam, model.rho_dust, T, opac, freq_ghz=FREQS, star=star))
flux = imgs.sum(axis=(1, 2))
alpha_mm = np.log(flux[1] / flux[0]) / np.log(FREQS[1] / FREQS[0])
print(f"pixel {PIX * 1e3:.1f} mas, {cam.n_rays} rays; total flux {flux[0]:.3f} Jy (220 GHz), {flux[1]:.3f} Jy (680 GHz)")
print(f"spectral index between them: alpha = {alpha_mm:.2f}  (Rayleigh-Jeans, optically thick: 2)")
h_nu_k = c.H_PLANCK * 680e9 / c.K_B
print(f"h nu / k at 680 GHz = {h_nu_k:.1f} K")
ext = np.array([1, -1, -1, 1]) * NPIX * PIX / 2
fig, ax = plt.subplots(1, 2, figsize=(9, 4))
for k in range(2):
    sb = imgs[k] / PIX**2 * 1e3                                        # mJy arcsec^-2
    im = ax[k].imshow(sb, origin="lower", extent=ext, cmap="inferno", norm=LogNorm(sb.max() / 300, sb.max()))
    ax[k].set(title=f"{FREQS[k]:g} GHz", xlabel="ΔRA [arcsec]", ylabel="ΔDec [arcsec]")
    fig.colorbar(im, ax=ax[k], label="mJy arcsec⁻²")
fig.tight_layout()"""),
        md("""**What the numbers mean.** The disc is several times brighter at 680 GHz, but the spectral index
α (F_ν ∝ ν^α) is *below* 2, the value of optically thick emission in the Rayleigh–Jeans limit: the
outer disc is at a few tens of K, not far above hν/k = 33 K at 680 GHz, so B_ν(T) there falls below
its Rayleigh–Jeans value. (Optically thin dust with κ ∝ ν^β would instead give α = 2 + β > 2: a
spectral index below ~2.5 is the sign of an optically thick or cold disc.) Where the disc is
optically thick the image traces T, which is axisymmetric in the semi-analytic model, so the
arms fade where τ ≫ 1 — more so at 680 GHz, where the dust opacity is higher."""),
        md("""## 5. What ALMA adds: the radiometer equation

Per visibility (one baseline, one 10 s integration, one polarisation, real or imaginary part):

σ_vis = √2 k T_sys / (η_a η_q A √(Δν t_int)),  A = π (12 m)²/4,

with T_sys from the ATM atmosphere at the scene's PWV and elevation, the receiver temperature, and
the efficiencies η_a (aperture: Ruze, spillover, blockage, taper) and η_q = 0.845 (correlator). For
natural weighting of N = N_bl N_int equal visibilities the Stokes-I image noise is
σ_vis/√(2N); Briggs weighting trades some of that sensitivity for a smaller beam. We use the
paper's setups: band 6 at 220 GHz with PWV 2.784 mm, band 9 at 680 GHz with PWV 0.472 mm."""),
        code("""def scene(f):
    band = {220.0: 6, 680.0: 9}[f]
    return Scene.paper_band(band, array="C40-5", time_s=1800.0, weighting="briggs:0.5", distance_pc=D_PC)

rms_pred = {}
for f in FREQS:
    sc = scene(f)
    cov = observe.coverage(sc)
    el = float(np.median(cov.elevation_deg))
    tsys = float(observe.system_temperature(f, sc.pwv_mm, el))
    area = np.pi * (12.0e2) ** 2 / 4                                          # cm^2
    eta_a = float(observe.antenna_efficiency(f))
    by_hand = np.sqrt(2) * c.K_B * tsys / (eta_a * 0.845 * area * np.sqrt(sc.bandwidth_ghz * 1e9 * sc.integration_s)) / c.JY
    sig = float(observe.sigma_visibility(f, sc.pwv_mm, el, sc.integration_s, sc.bandwidth_ghz))
    n_int = cov.u.shape[0]
    rms_nat = observe.natural_image_rms(cov.sigma_vis_rms, cov.n_baselines, n_int)
    # Briggs weights depend on the uv cell = 1/(image field): the observed image is 2 x NPIX pixels of PIX
    w = observe.uv.imaging_weights(cov.u, cov.v, cov.sigma_vis, sc.weighting, 2 * NPIX, np.radians(PIX / 3600))
    rms_briggs = rms_pred[f] = observe.predict_rms(cov, w)
    print(f"{f:g} GHz: elevation {el:.1f} deg, T_sys = {tsys:.0f} K, eta_a = {eta_a:.3f}, "
          f"sigma_vis = {sig * 1e3:.2f} mJy (by hand {by_hand * 1e3:.2f}); "
          f"{cov.n_baselines} baselines x {n_int} integrations -> "
          f"natural RMS {rms_nat * 1e6:.1f} uJy/beam, Briggs 0.5 {rms_briggs * 1e6:.1f} uJy/beam")
    assert abs(by_hand / sig - 1) < 1e-10"""),
        md("""The 680 GHz noise is several times higher: T_sys is ~3.5× larger (the atmosphere is far more
opaque in band 9 even at 0.47 mm PWV, and the receiver is noisier), and the aperture efficiency is
lower (Ruze loss of the 25 µm surface). With Briggs 0.5 the noise is ~12 % above natural weighting
(the price of a smaller beam)."""),
        md("""## 6. The synthetic observation: beam mode and uv mode

* **beam mode** (fast, ~10 ms once compiled): sky × primary beam, convolved with the Gaussian
  restoring beam, plus noise with the beam's correlation and the predicted RMS. It assumes the
  array recovers all the flux.
* **uv mode** (faithful): visibilities at the array's real (u, v) tracks (NUFFT), thermal noise per
  visibility, Briggs weighting, dirty image, Högbom CLEAN, restored image. It loses the flux on
  scales larger than the maximum recoverable scale (MRS).

`mode="auto"` picks beam mode only if ≥ 90 % of the flux survives at the short baselines.
Observed images are in **Jy/beam**."""),
        code("""key = jax.random.PRNGKey(0)
obs = {}
for k, f in enumerate(FREQS):
    sky = SkyModel(imgs[k], pixel_arcsec=PIX, freq_ghz=f, dec_deg=-24.0)
    for mode in ("beam", "uv"):
        o = observe.observe(sky, scene(f), jax.random.fold_in(key, k), mode=mode)
        obs[f, mode] = o
        print(f"{f:g} GHz {mode:4s}: beam {o.beam.bmaj:.3f}\\" x {o.beam.bmin:.3f}\\", RMS {o.rms_jy_beam * 1e6:.1f} uJy/beam, "
              f"flux model {o.flux_model_jy:.3f} Jy -> recovered {o.flux_recovered_jy:.3f} Jy, "
              f"peak/RMS {o.image.max() / o.rms_jy_beam:.0f}")
    print(f"   uv mode: RMS measured on the noise {obs[f, 'uv'].extras['rms_measured_jy_beam'] * 1e6:.1f} uJy/beam; "
          f"MRS {obs[f, 'uv'].extras['mrs_arcsec']:.2f}\\"; mode='auto' would choose:",
          observe.choose_mode(sky, scene(f), observe.coverage(scene(f)))[1])
    assert abs(obs[f, "beam"].rms_jy_beam / rms_pred[f] - 1) < 1e-9      # the radiometer-equation RMS above
# beam mode conserves flux (primary beam ~ 1 across a 2" disc at 220 GHz)
assert abs(obs[220.0, "beam"].flux_recovered_jy / obs[220.0, "beam"].flux_model_jy - 1) < 0.02"""),
        code("""fig, ax = plt.subplots(2, 2, figsize=(9, 8))
for i, f in enumerate(FREQS):
    for j, mode in enumerate(("beam", "uv")):
        o = obs[f, mode]
        n = o.image.shape[0]
        e = np.array([1, -1, -1, 1]) * n * o.pixel_arcsec / 2
        floor = 3 * o.rms_jy_beam                                       # black: below 3 sigma
        im = ax[i, j].imshow(np.maximum(o.image, floor) * 1e3, origin="lower", extent=e, cmap="inferno",
                             norm=LogNorm(1e3 * floor, 1e3 * o.image.max()))
        lim = NPIX * PIX / 2
        ax[i, j].set(xlim=(lim, -lim), ylim=(-lim, lim), title=f"{f:g} GHz, {mode} mode")
        fig.colorbar(im, ax=ax[i, j], label="mJy/beam")
fig.tight_layout()"""),
        md("""At 220 GHz the two modes agree: C40-5's maximum recoverable scale (~2.7″) exceeds the disc, the
CLEANed image recovers the flux, and the uv-mode noise measured on a noise-only image matches the
radiometer prediction. At 680 GHz the MRS (~0.9″) is smaller than the disc and uv mode loses
~20 % of the flux, which beam mode cannot know about. `auto` asks for ≥ 90 % of the flux at the
5th-percentile baseline — a conservative test that sends both bands to uv mode here."""),
        md("""## 7. Detectability

Three numbers (details and tests on the *Detectability* page):

* **S/N_spiral** — the matched-filter significance of the spirals: the noise-free non-axisymmetric
  part of the observed image, s = B * [PB · (x − ⟨x⟩_φ)], projected on itself,
  sᵀs / √(sᵀCs), with C the covariance of the beam-correlated noise. It grows like the square root
  of the number of beams the arms cover; it is what an ideal observer (who knows the spiral) sees.
* **arm check** — what an astronomer looking at the noisy image sees: in rings one beam wide, the
  mean arm minus mean interarm brightness must exceed 3σ over at least one beam of radius.
* **p(detected)** — the probability that the arm check succeeds at this S/N_spiral, from the
  calibration against noisy beam-mode observations (`experiments/detect_calibration.py`; S/N₅₀ ≈ 30,
  uncertain by a factor of a few at 680 GHz: treat 0.1 < p < 0.9 as marginal).

We compute them on the beam-mode observations (the mode the calibration was made in)."""),
        code("""cal = detect.load_calibration()
geom_sky = detect.disc_geometry((NPIX, NPIX), PIX)                 # face-on, centred on the star
r_edge = float(np.asarray(prof.r)[np.nonzero(np.asarray(prof.sigma) > 0)[0][-1]]) / c.AU
snrs, templates = {}, {}
for f in FREQS:
    o = obs[f, "beam"]
    n_out = o.image.shape[0]
    pb = observe.uv.primary_beam((NPIX, NPIX), PIX, f)
    s = np.asarray(detect.spiral_signal(imgs[FREQS.index(f)], geom_sky, o.beam, PIX, pb, n_out=n_out))
    P = detect.beam_noise_power((n_out, n_out), o.beam, PIX, o.rms_jy_beam)
    snr = float(detect.matched_filter_snr(s, P))
    rings = detect.contrast_rings(s, detect.disc_geometry((n_out, n_out), PIX), o.beam, r_max=r_edge / D_PC)
    chk = detect.spiral_check(o.image, rings, o.rms_jy_beam)
    p = float(cal.probability(snr)) if cal is not None else float("nan")
    snrs[f], templates[f] = snr, s / o.rms_jy_beam
    print(f"{f:g} GHz: S/N_spiral = {snr:.1f}, p(detected) = {p:.2f}, arm check on the noisy image: "
          f"{'detected' if chk['detected'] else 'not detected'} ({100 * chk['fraction']:.0f} % of the rings above 3 sigma)")
# S/N_spiral is linear in the spiral: doubling the noise halves it
o = obs[220.0, "beam"]
s = np.asarray(detect.spiral_signal(imgs[0], geom_sky, o.beam, PIX, observe.uv.primary_beam((NPIX, NPIX), PIX, 220.0), n_out=o.image.shape[0]))
P2 = detect.beam_noise_power(o.image.shape, o.beam, PIX, 2 * o.rms_jy_beam)
assert abs(float(detect.matched_filter_snr(s, P2)) / snrs[220.0] - 0.5) < 1e-9"""),
        code("""fig, ax = plt.subplots(1, 2, figsize=(9, 4))
for k, f in enumerate(FREQS):
    t = templates[f]; n = t.shape[0]; e = np.array([1, -1, -1, 1]) * n * PIX / 2; v = np.abs(t).max()
    im = ax[k].imshow(t, origin="lower", extent=e, cmap="RdBu_r", vmin=-v, vmax=v)
    ax[k].set(title=f"{f:g} GHz: spiral template s / sigma", xlabel="ΔRA [arcsec]", ylabel="ΔDec [arcsec]")
    fig.colorbar(im, ax=ax[k], label="s / σ")
fig.tight_layout()"""),
        md("""The template is the noise-free non-axisymmetric part of what ALMA sees, in units of the noise:
where |s|/σ exceeds a few over more than a beam, the arms stand out in the image."""),
        md("""How to read them: S/N_spiral of a few is a spiral that is there in principle but would not be
seen by eye; p(detected) turns it into the chance that the arms stand out at 3σ in an image like
this one. When this tutorial was written both came out detected: S/N_spiral ≈ 170 and p ≈ 1 at
220 GHz, S/N_spiral ≈ 70 and p ≈ 0.96 at 680 GHz (without the star's heating, `star=None` in
step 3, the disc is about half as bright at 220 GHz and S/N_spiral drops to ≈ 40 and ≈ 8, measured on
128² pixels and a finer grid). The 680 GHz map has the finer beam, but its noise is higher and its arms weaker (the
disc is optically thicker and the semi-analytic temperature is axisymmetric): in this model the
spirals are easier to detect at 220 GHz — the opposite of the paper's conclusion for its 140 pc
discs; the reasons are discussed on the *Detectability* page."""),
        md("""## 8. The same scene in one call: `sgdisc.pipeline.run`

`pipeline.run` (the `sgdisc run` command) does all of the above from one TOML-like dict, choosing
the grid, pixel size and field from the beam (`fidelity = "auto"`, with its reasons recorded), and
writes `model.h5`, `sky_*.fits` (Jy/pixel), `obs_*.fits` (Jy/beam), previews and `summary.json`.
Here: the same disc, star and array, 220 GHz only, beam mode. Its pixels (bmin/5), grid and imaging
method are its own choice (under `fidelity = "auto"` a face-on, vertically isothermal disc is imaged
with the exact thin-disc formal solution, `sgdisc.rt.thin`, instead of the 3D ray trace; see
*How fidelity is chosen*), so its S/N_spiral is close to, not identical with, the one above: the
comparison checks the two imaging paths against each other."""),
        code("""cfg = pipeline.default_config()
cfg["disc"]["mdot_msun_yr"], cfg["disc"]["r_out_au"], cfg["spiral"]["m"] = MDOT, R_OUT, M_ARMS
cfg["scene"].update(freq_ghz=[220.0], distance_pc=D_PC, array="C40-5", time_s=1800.0, mode="beam")
out_dir = tempfile.mkdtemp(prefix="sgdisc_tutorial_")
summary = pipeline.run(cfg, out_dir=out_dir, log=None)
print(sorted(os.listdir(out_dir)))
o = summary["observations"]["220GHz"]
print(json.dumps({k: o[k] for k in ("mode", "beam_arcsec", "rms_jy_beam", "flux_model_jy", "peak_snr",
                                    "snr_spiral", "p_detect_spiral", "spiral_check_noisy")}, indent=1))
print("fidelity choices:", {k: v["value"] for k, v in summary["fidelity"]["choices"].items() if k != "image"})
print("timings [s]:", summary["timings_s"])
assert summary["disc"]["q"] == summary["disc"]["mass_msun"] and o["mode"] == "beam"
# the same physics on a different grid and pixel size: the spiral S/N agrees to well within 25 %
print(f"S/N_spiral: pipeline {o['snr_spiral']:.1f} vs stage by stage {snrs[220.0]:.1f}")
assert abs(o["snr_spiral"] / snrs[220.0] - 1) < 0.25"""),
        code("""from IPython.display import Image, display
display(Image(filename=os.path.join(out_dir, "preview_220GHz.png")))   # sky model | observation, contours at 3 sigma steps"""),
        md("""Next: change `cfg` (Ṁ, distance, array, `time_s`, inclination, `dust.trapping = True`) and
rerun; `examples/default_scene.toml` lists every key. To map detectability over a grid of discs,
see *Parameter scans* and *Scanning on a Dask cluster* (the `detect` quantity set)."""),
    ]
    return nb


def a_fit():
    nb = nbf.v4.new_notebook()
    md, code = nbf.v4.new_markdown_cell, nbf.v4.new_code_cell
    nb.cells = [
        md("""# Fitting a self-gravitating disc to an ALMA image

Given an observed continuum image, which steady Q = 2 disc (Ṁ, R_out, inclination, PA, ...)
explains it best, how well are its parameters determined, and is the fit acceptable at all?
`sgdisc.fit` answers this with gradients: the forward model θ → disc profile → image is
differentiable end to end (including the disc solver's root, through implicit gradients), so a
Levenberg–Marquardt fit takes seconds to a minute instead of an MCMC over a grid.

The plan: make a synthetic observation whose truth we know, at **higher fidelity than the fit
model** (a 3D ray trace of the disc's sech² vertical structure; the fit uses the thin-disc formal
solution, `sgdisc.rt.thin`), with independent noise; fit it; compare with the truth.

**Shrunk to run in about a minute on a 2-core laptop** (the test suite executes it): a 40 au disc at
100 pc, 345 GHz, C40-5 for 5 min, beam mode, an 80²-pixel image, four free parameters, one start
per arm number, m ∈ {4, 8}."""),
        code("""import os, tempfile
import numpy as np
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import sgdisc
from sgdisc import constants as c, structure, dust, rt, fit, observe
from sgdisc.observe import Scene, SkyModel"""),
        md("""## 1. The synthetic observation

A disc with log Ṁ = −7 (M☉/yr), R_out = 40 au and m = 4 arms, inclined 25° at PA 60°, ray traced in
3D (semi-analytic, accretion-heated temperatures; no star), observed in beam mode with the
radiometer noise of the scene."""),
        code("""TRUTH = {"log_mdot": -7.0, "r_out_au": 40.0, "incl_deg": 25.0, "pa_deg": 60.0}
D_PC, FREQ, M_TRUE, NPIX = 100.0, 345.0, 4, 80
PIX = 1.3 * 2.3 * TRUTH["r_out_au"] / D_PC / NPIX                          # arcsec per pixel
prof = sgdisc.solve_disc(10 ** TRUTH["log_mdot"], TRUTH["r_out_au"])
model3d = structure.build_disc_model(prof, spiral=structure.make_spiral_params(m=M_TRUE),
                                     dust=dust.make_dust_params(a_max=2000.0, n_dust=1))
T = rt.dust_temperature("semi-analytic", model3d.grid, rho=model3d.rho_dust, profile=prof).temperature
kabs, ksca, g, lam = model3d.dust_opacities()
cam = rt.make_camera(model3d.grid, NPIX, pixel_arcsec=PIX, distance_pc=D_PC,
                     incl_deg=TRUTH["incl_deg"], pa_deg=TRUTH["pa_deg"])
sky = np.asarray(rt.render_image(cam, model3d.rho_dust, T, [dict(lam_um=lam, kabs=kabs[0], ksca=ksca[0], g=g[0])],
                                 freq_ghz=[FREQ]))[0]
scene = Scene(freq_ghz=FREQ, array="C40-5", time_s=300.0, pwv_mm=1.262, weighting="briggs:0.5")
obs = observe.observe(SkyModel(sky, PIX, FREQ), scene, jax.random.PRNGKey(11), mode="beam")
print(f"q = {float(sgdisc.mass_ratio(prof)):.3f}; sky flux {sky.sum():.3f} Jy; beam {obs.beam.bmaj:.3f}\\" x "
      f"{obs.beam.bmin:.3f}\\"; RMS {obs.rms_jy_beam * 1e6:.0f} uJy/beam; peak/RMS {obs.image.max() / obs.rms_jy_beam:.0f}")
path = os.path.join(tempfile.mkdtemp(prefix="sgdisc_fit_"), "obs.fits")
observe.write_observation(path, obs)                      # what an observer would hand over: a FITS image
data = fit.read_image_data(path)                          # image (Jy/beam), pixel, beam, NOISERMS, frequency
print(data.npix, "pixels of", f"{data.pixel_arcsec * 1e3:.1f} mas; noise {data.rms_jy_beam * 1e6:.0f} uJy/beam")"""),
        md("""## 2. The loss: χ² with the beam-correlated noise

The noise of a restored ALMA image is correlated over a beam, so a pixel-by-pixel χ² would count
each beam's worth of noise ~30 times. `sgdisc.fit` uses the exact quadratic form χ² = rᵀC⁻¹r of
the observe stage's noise (white noise convolved with the beam), which is diagonal in Fourier
space: χ² = (1/N) Σ_k |r̃_k|²/P_k, restricted to the spatial frequencies the beam actually passes.
For pure noise this χ² follows χ²(n_data) exactly, so χ²/dof is a real goodness-of-fit number.
(With visibilities, `fit.read_vis_data`, the loss is the standard Σ|V − V_model|²/σ².)

The fit model is the thin-disc image of the same physics (`fit.ThinDiscModel`), on the data's own
pixel grid. Parameters are mapped to unconstrained coordinates (bounded ones through a logistic
map), so the optimiser never leaves their ranges. Besides Ṁ, R_out, inclination and PA we fit the
disc centre (`dx_arcsec`, `dy_arcsec`, east and north of the phase centre), which an observer never
knows to a fraction of a pixel."""),
        code("""mdl = fit.ThinDiscModel.for_data(data, distance_pc=D_PC, n_radii=128)
init = {"log_mdot": -7.3, "r_out_au": 48.0, "incl_deg": 18.0, "pa_deg": 50.0}   # deliberately off
prob = fit.FitProblem(mdl, data, free=tuple(TRUTH) + ("dx_arcsec", "dy_arcsec"), init=init,
                      specs={"r_out_au": {"hi": 80.0}})
print("free:", prob.free, "| data:", prob.n_data, "Fourier modes (about 3.5 per beam area)")"""),
        md("""## 3. The fit

Levenberg–Marquardt (optimistix) from the start above, for m = 4 and m = 8 arms (m is discrete: the
fit is profiled over it, and the best m is the one with the lowest χ²). Uncertainties come from the
Laplace approximation: the Hessian of χ²/2 at the optimum, mapped to the physical parameters."""),
        code("""res = fit.fit(prob, m_values=(4, 8), n_starts=1, max_steps=60)
b = res.best
print(f"best m = {b.m}; converged: {b.best.converged} ({b.best.message}); wall time {res.timings['total']:.0f} s")
print(f"{'parameter':>10} {'truth':>8} {'fit':>9} {'1 sigma':>8} {'(fit - truth)/sigma':>20}")
for k in prob.free:
    if k in TRUTH:
        print(f"{k:>10} {TRUTH[k]:>8g} {b.params[k]:>9.4g} {b.errors[k]:>8.2g} {(b.params[k] - TRUTH[k]) / b.errors[k]:>20.1f}")
    else:
        print(f"{k:>10} {'':>8} {b.params[k]:>9.4g} {b.errors[k]:>8.2g}")
print("chi2 / dof =", f"{b.gof['chi2']:.1f} / {b.gof['dof']} = {b.gof['chi2_reduced']:.3f}; p = {b.gof['p_value']:.2f}")
print("m profile:", [(r["m"], round(r["delta_chi2"], 1)) for r in res.m_profile()])
print("disc of the best fit:", {k: (round(v, 4) if isinstance(v, float) else v) for k, v in b.disc.items()})
print("verdict:", res.summary()["verdict"])
assert b.best.converged and abs(b.params["log_mdot"] - TRUTH["log_mdot"]) < 0.1
assert abs(b.params["r_out_au"] / TRUTH["r_out_au"] - 1) < 0.1"""),
        md("""**Reading the numbers.** log Ṁ and R_out come back within a few per cent (the issue's targets:
0.1 dex and 10 %), and χ²/dof ≈ 1: a self-gravitating disc explains this image. The formal
1σ errors are small (the image has a peak S/N of ~200 and many beams), so the remaining
offsets of a few σ, e.g. in the inclination, are the **model error** of the thin-disc approximation against the 3D truth
(the thin model neglects the disc's thickness, which shifts emission by ~(H/R) tan i), not noise:
with data this good the fit model's fidelity, not the noise, sets the accuracy. The arm number is
picked by Δχ² (the m profile above). When this tutorial was written: log Ṁ −7.003 ± 0.001,
R_out 40.2 ± 0.1 au, i 23.7 ± 0.5°, χ²/dof ≈ 1.1, m = 4 preferred over m = 8 by Δχ² ≈ 6; about
a minute of fitting on a loaded 2-core machine, most of it compilation."""),
        code("""z = jnp.asarray(b.best.z)
model_img = np.asarray(prob.loss.model_image(prob.sky(z, float(b.m))))
resid = data.image - model_img
fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
e = np.array([1, -1, -1, 1]) * data.npix * data.pixel_arcsec / 2
for a, img, title in zip(ax, (data.image * 1e3, model_img * 1e3, resid / data.rms_jy_beam),
                         ("data [mJy/beam]", f"best-fit thin model, m = {b.m} [mJy/beam]", "residual / σ")):
    im = a.imshow(img, origin="lower", extent=e, cmap="RdBu_r" if "σ" in title else "inferno")
    a.set(title=title, xlabel="ΔRA [arcsec]"); fig.colorbar(im, ax=a)
fig.tight_layout()
print(f"residual RMS = {resid.std() / data.rms_jy_beam:.2f} sigma")"""),
        code("""corner = os.path.join(os.path.dirname(path), "corner.png")
fit.corner_plot(corner, b, prob.free, truth=TRUTH, title="Laplace approximation (1 and 2 sigma)")
from IPython.display import Image, display
display(Image(filename=corner))"""),
        md("""## Next

* Fit visibilities instead (`fit.vis_data_from_observation(obs)` of a uv-mode observation, or
  `fit.read_vis_data("vis.npz")`): the uv-plane χ² needs no imaging and is the standard in the field.
* Free more parameters: `t_irr_k`, `a_max_mm`, `dust_to_gas`, `dx_arcsec`, `dy_arcsec`
  (`fit.PARAM_NAMES`); use `n_starts > 1` for multiple random starts.
* A disc that is *not* self-gravitating (say a smooth power-law disc with planet-driven arms) gives
  χ²/dof ≫ 1 and the verdict "poor fit": the fit reports that no disc of this family explains the
  data instead of forcing a good-looking answer.
* The same from the command line: `sgdisc fit OBS.fits --config scene.toml [--uv VIS.npz] --out fit/`
  writes `fit.json`, the model and residual images and the corner plot."""),
    ]
    return nb


def frank_residuals():
    nb = nbf.v4.new_notebook()
    md, code = nbf.v4.new_markdown_cell, nbf.v4.new_code_cell
    nb.cells = [
        md("""# frank on sgdisc's visibilities: the axisymmetric disc removed, the spirals left

How an observer looks for spirals in ALMA continuum visibilities: fit the *axisymmetric* part of
the disc in the uv plane with **frank** (Jennings et al. 2020, MNRAS 495, 3209; a Gaussian-process
fit of the brightness profile I(r) as a Fourier–Bessel series to the deprojected visibilities),
subtract frank's model from the visibilities, and image what is left. Whatever is not
axisymmetric — here the spiral arms of a self-gravitating disc — stays in the residual map.

The steps: `sgdisc run` a small scene in uv mode (it writes `vis_220GHz.uvfits`) → read the
UVFITS → the disc centre and geometry → the frank fit (Rmax, N, α, w_smooth) → the profile and its
uncertainty against the true azimuthally averaged sky, and against sgdisc's own frank-style fit
(`sgdisc.blind`) → the residual visibilities imaged and CLEANed, ±3σ contours, σ measured
off-source → are the spirals there?

**Shrunk to run in under a minute** (the test suite executes it; about 40 s on a loaded 2-core machine): the compact disc of the
*ALMA image* tutorial (R_out = 50 au, Ṁ = 2.8 × 10⁻⁷ M☉/yr, m = 6 arms) at 50 pc, face-on,
220 GHz, C40-5 for 5 min (23 400 visibilities), no blind search."""),
        code("""import os, sys, json, shutil, subprocess, tempfile, time
import logging, warnings
import numpy as np
import matplotlib.pyplot as plt
from scipy.special import jn_zeros
from frank.geometry import FitGeometryGaussian
from frank.radial_fitters import FrankFitter
from sgdisc import blind
from sgdisc.observe import uvfits, read_sky_model, uv as ouv, noise_image, fit_psf, restore
from sgdisc.observe.clean import clean, circular_mask

logging.getLogger().setLevel(logging.WARNING)          # frank logs each fit at INFO level
warnings.filterwarnings("ignore", module="frank")     # scipy's SparseEfficiencyWarning inside frank's filter
ARCSEC = np.pi / 180 / 3600                           # radians per arcsec"""),
        md("""## 1. The observation: `sgdisc run` in uv mode

A configuration file as a user would write it; `sgdisc run` writes the sky model
(`sky_220GHz.fits`, Jy/pixel: the truth we compare with), the CLEANed image, and the visibilities
as `vis_220GHz.npz` and `vis_220GHz.uvfits` (random-groups UVFITS, the format CASA's
`importuvfits`, pyuvdata, AIPS and Difmap read)."""),
        code("""toml = \"\"\"
seed = 1
[disc]
mdot_msun_yr = 2.8e-7
r_out_au = 50.0
[spiral]
m = 6
[scene]
freq_ghz = [220.0]
distance_pc = 50.0
array = "C40-5"
time_s = 300.0
mode = "uv"
[detect]
blind = false
\"\"\"
work = tempfile.mkdtemp(prefix="sgdisc_frank_")
with open(os.path.join(work, "scene.toml"), "w") as f:
    f.write(toml)
run_dir = os.path.join(work, "run")
t0 = time.perf_counter()
# the same as typing `sgdisc run scene.toml --out run --no-previews` in a shell
sgdisc_cli = [shutil.which("sgdisc")] if shutil.which("sgdisc") else [sys.executable, "-m", "sgdisc.cli"]
p = subprocess.run(sgdisc_cli + ["run", os.path.join(work, "scene.toml"), "--out", run_dir, "--no-previews"],
                   capture_output=True, text=True)
print(p.stdout[-600:], p.stderr[-2000:])
assert p.returncode == 0
print(f"sgdisc run: {time.perf_counter() - t0:.0f} s wall; files:", sorted(os.listdir(run_dir)))
summary = json.load(open(os.path.join(run_dir, "summary.json")))
o = summary["observations"]["220GHz"]
print(f"beam {o['beam_arcsec'][0]:.3f}\\" x {o['beam_arcsec'][1]:.3f}\\", thermal RMS {o['rms_jy_beam'] * 1e6:.0f} uJy/beam "
      f"(Briggs 0.5), peak S/N {o['peak_snr']:.0f}, sky-model flux {o['flux_model_jy']:.3f} Jy")"""),
        md("""## 2. Read the UVFITS

`sgdisc.observe.uvfits.read_uvfits` returns u, v [wavelengths] in sgdisc's convention
(V = Σ I e^{−2πi(ul+vm)}, the one frank uses too), Stokes-I visibilities and their σ per real
or imaginary part, so frank's weights are w = 1/σ². (Any reader would do: pyuvdata gives the same
numbers, see docs/observe.md.) The sky model is read only to compare with the truth."""),
        code("""vt = uvfits.read_uvfits(os.path.join(run_dir, "vis_220GHz.uvfits"))
u, v, V, w = vt.u, vt.v, vt.vis, vt.weights
q = np.hypot(u, v)
print(f"{vt.n_vis} visibilities at {vt.freq_ghz:g} GHz, baselines {q.min() / 1e3:.0f}-{q.max() / 1e3:.0f} klambda, "
      f"sigma per visibility {np.median(vt.sigma) * 1e3:.1f} mJy")
sky = read_sky_model(os.path.join(run_dir, "sky_220GHz.fits"))
n, pix = sky.image.shape[0], sky.pixel_arcsec
# the observed sky is the model times the primary beam (the disc's edge at 1" is 0.4 % down at 220 GHz)
sky_pb = sky.image * ouv.primary_beam(sky.image.shape, pix, vt.freq_ghz)
print(f"sky model: {n}^2 pixels of {pix * 1e3:.1f} mas, flux {sky.image.sum():.4f} Jy ({sky_pb.sum():.4f} Jy "
      "after the primary beam)")"""),
        md("""## 3. Geometry: centre, inclination, position angle

frank deprojects the visibilities, q' = √(u'² + (v' cos i)²) in the frame of the major axis, after
moving the disc centre to the phase centre. The disc is face-on (the scene's `inclination_deg = 0`,
which an observer would take from an earlier fit or the literature), so only the centre is fitted:
`FitGeometryGaussian(inc_pa=(0, 0))` fits a 2D Gaussian to the visibilities, whose phase gives
the centre to a small fraction of the beam for any point-symmetric source. sgdisc's sky images have
the disc centre on a pixel corner, half a pixel from the phase centre in both axes, so the fit
should find |ΔRA| = |ΔDec| = pixel/2."""),
        code("""geom = FitGeometryGaussian(inc_pa=(0.0, 0.0))
geom.fit(u, v, V, w)
print(f"fitted centre: dRA = {geom.dRA * 1e3:+.2f} mas, dDec = {geom.dDec * 1e3:+.2f} mas "
      f"(half a pixel: {pix / 2 * 1e3:.2f} mas); inc = {geom.inc:g} deg, PA = {geom.PA:g} deg (fixed)")
assert abs(abs(geom.dRA) - pix / 2) < 0.05 * pix and abs(abs(geom.dDec) - pix / 2) < 0.05 * pix"""),
        md("""## 4. The frank fit, and why these hyperparameters

* **Rmax = 1.6″** (80 au): the profile is forced to zero at Rmax, so Rmax must lie beyond any
  emission; frank's advice is ~1.5× the disc's outer radius (here 1.0″).
* **N = 28** collocation points, r_k = Rmax j₀ₖ/j₀ₙ. The largest spatial frequency of the
  series is Q_max = j₀ₙ/(2π Rmax); it must reach the longest baseline (frank warns otherwise).
  N = 14 just reaches it (1.05 q_max); N = 28 goes to 2.25 q_max, samples the profile every ~0.06″
  (a quarter of the beam) and lets the prior extrapolate the visibilities a little beyond the data.
  N = 50 gives the same profile (to 0.03 %) several times slower; Rmax = 2″ with N = 35 (the same
  Q_max) moves it by 0.8 % (median inside the disc; 2 % at the edge).
* **α = 1.05, w_smooth = 10⁻⁴** (frank's defaults). α − 1 is the strength of the inverse-Gamma prior on
  the power spectrum: close to 1, the data decide wherever they have S/N, and the prior only takes
  over beyond the longest baseline, where the spectrum falls. w_smooth penalises a rough power
  spectrum; 10⁻⁴ only damps noise-driven wiggles. At this S/N (peak ~4000) the fit hardly
  depends on either: α = 1.3 moves the profile inside the disc by < 1 %, w_smooth = 10⁻² by 0.5 %
  (median; 2 % at the outer edge).
* Weights 1/σ² straight from the UVFITS (frank assumes them correct in absolute terms: its
  uncertainties scale with them)."""),
        code("""RMAX, N = 1.6, 28
q_max_series = jn_zeros(0, N + 1)[-1] / (2 * np.pi * RMAX * ARCSEC)
print(f"Q_max of the series = {q_max_series / 1e3:.0f} klambda = {q_max_series / q.max():.2f} x the longest baseline")
t0 = time.perf_counter()
ff = FrankFitter(Rmax=RMAX, N=N, geometry=geom, alpha=1.05, weights_smooth=1e-4, verbose=False)
sol = ff.fit(u, v, V, w)
I_err = np.sqrt(np.diag(sol.covariance))                       # Jy/sr, the posterior's 1 sigma
flux_frank = float(np.real(sol.predict_deprojected(np.array([0.0]))[0]))   # V(q = 0): the total flux
print(f"frank: {time.perf_counter() - t0:.1f} s; "
      f"total flux {flux_frank:.4f} Jy against {sky_pb.sum():.4f} Jy in the sky model "
      f"({100 * (flux_frank / sky_pb.sum() - 1):+.2f} %)")
v_short = float(np.real(sol.predict_deprojected(np.array([q.min()]))[0]))
print(f"at the shortest baseline ({q.min() / 1e3:.0f} klambda) V = {v_short:.4f} Jy = {v_short / flux_frank:.3f} V(0): "
      "the 2\\" disc is barely resolved there, so V(0) is a short extrapolation")
# 5 %: ALMA's band-6 absolute flux calibration; noise gives ~1e-4 here, so what could fail it is a wrong
# weight, unit or sign (the centre), or missing short spacings (a disc larger than the recoverable scale)
assert abs(flux_frank / sky_pb.sum() - 1) < 0.05"""),
        md("""## 5. The profile against the truth

The truth is the azimuthal average of the sky model (with the primary beam), in rings half a pixel
wide about the disc centre. frank's I(r) can differ from it in two ways: noise (its error bars)
and resolution — structure finer than the longest baseline (the unresolved central peak, the
sharp outer edge) is not in the data. To separate the two, frank is also run, with the same
settings, on the *noise-free visibilities of the axisymmetric truth* at the same uv points: that is
"the truth as this observation can see it", and the real fit should match it within its error
bars. The spiral arms add no m = 0 signal to first order, so they do not bias the profile.

The same fit with `sgdisc.blind.make_axisymmetric_fit` (sgdisc's own frank-style operator, used
by the blind spiral search: the same DHT, the critical-filter prior without the smoothness term,
visibilities averaged in q bins) should agree with frank."""),
        code("""yy, xx = np.mgrid[:n, :n]
c0 = (n - 1) / 2                                           # disc centre: the central pixel corner
# the azimuthal average on the pixel grid: the mean over the pixels at exactly the same radius (the 8
# pixels related by the grid's symmetries; this removes every m that is not a multiple of 4: the arms' m = 6)
key = (2 * (xx - c0)).astype(int) ** 2 + (2 * (yy - c0)).astype(int) ** 2
radii, ring = np.unique(key, return_inverse=True)
ring = ring.reshape(n, n)
cnt = np.bincount(ring.ravel())
r_true = np.sqrt(radii) / 2 * pix                          # arcsec
ring_mean = np.bincount(ring.ravel(), sky_pb.ravel()) / cnt
sky_axi = ring_mean[ring]                                  # Jy/pixel: the axisymmetric truth
I_true = ring_mean / (pix * ARCSEC) ** 2                   # Jy/sr
# its noise-free visibilities at the observed (u, v), and frank on them
V_axi = np.asarray(ouv.visibilities_nufft(sky_axi, u, v, pix * ARCSEC))
sol_nf = FrankFitter(Rmax=RMAX, N=N, geometry=geom, alpha=1.05, weights_smooth=1e-4, verbose=False).fit(u, v, V_axi, w)
# sgdisc.blind's fit: centre_offset_pix = (dj, di) of the disc centre in model pixels (the inverse of frank's shift)
bf = blind.make_axisymmetric_fit(u, v, vt.sigma, 0.0, 0.0, RMAX, vis_for_prior=V, n_terms=N,
                                 centre_offset_pix=(-geom.dDec / pix, geom.dRA / pix), pixel_arcsec=pix)
I_blind = np.asarray(bf.coefficients(V * bf.phase))
assert np.allclose(bf.r_k_arcsec, sol.r, rtol=1e-12)      # the same collocation points
print(f"{'r [arcsec]':>10} {'frank [Jy/sr]':>14} {'1 sigma':>9} {'truth':>10} {'frank/truth-1':>14} "
      f"{'(frank-seen)/sigma':>19} {'blind/frank-1':>14}")
checks = []
for r0 in (0.3, 0.5, 0.7):
    k = int(np.argmin(np.abs(sol.r - r0)))
    t = np.interp(sol.r[k], r_true, I_true)
    z = (sol.mean[k] - sol_nf.mean[k]) / I_err[k]
    checks.append((sol.mean[k] / t - 1, z, I_blind[k] / sol.mean[k] - 1))
    print(f"{sol.r[k]:>10.3f} {sol.mean[k]:>14.4e} {I_err[k]:>9.1e} {t:>10.4e} {checks[-1][0]:>+14.3f} {z:>+19.1f} "
          f"{checks[-1][2]:>+14.3f}")
inside = sol.r < 1.0
k_max = int(np.argmax(np.abs(I_blind - sol.mean) * inside))
print(f"blind vs frank inside the disc: max |difference| = {np.max(np.abs(I_blind - sol.mean)[inside]) / sol.mean.max():.3f} "
      f"of the peak (at r = {sol.r[k_max]:.2f}\\"), median {np.median(np.abs(I_blind - sol.mean)[inside]) / sol.mean.max():.4f}")
# Tolerances. Against the truth: 5 %, the resolution limit at these radii (frank on the noise-free truth is off by
# 1-3 % there; the unresolved centre and the edge at 1" are off by more and are not checked). Against what the
# observation can see (frank on the noise-free axisymmetric truth): 3 sigma of frank's own error bars (measured
# <= 0.6 sigma), so that a biased fit fails (at this S/N frank's error bars depend little on the weights' scale,
# which the noise check of section 6 tests instead). sgdisc.blind against frank: 3 % of the peak,
# the spread the two priors leave where the data constrain least (tests/test_blind.py: 2 % on a ring).
for rel, z, _ in checks:
    assert abs(rel) < 0.05 and abs(z) < 3.0
assert np.max(np.abs(I_blind - sol.mean)[inside]) < 0.03 * sol.mean.max()"""),
        code("""fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
a = ax[0]
a.plot(r_true, I_true / 1e10, "k-", lw=1, label="truth (azimuthal average of the sky model)")
a.plot(sol.r, sol.mean / 1e10, "C0o-", ms=3, label=f"frank (Rmax = {RMAX}\\", N = {N})")
a.plot(sol.r, sol_nf.mean / 1e10, "C2--", lw=1, label="frank on the noise-free axisymmetric truth")
a.plot(bf.r_k_arcsec, I_blind / 1e10, "C3x", ms=5, label="sgdisc.blind fit")
a.set(xlabel="r [arcsec]", ylabel="I [10¹⁰ Jy/sr]", xlim=(0, RMAX),
      title=f"frank flux {flux_frank:.3f} Jy, sky model {sky_pb.sum():.3f} Jy")
a.title.set_fontsize(9); a.legend(fontsize=7)
a = ax[1]                                                  # the same, relative to the truth at frank's radii
t_k = np.interp(sol.r, r_true, I_true)
d = sol.r < 1.0
a.fill_between(sol.r[d], -3 * I_err[d] / t_k[d], 3 * I_err[d] / t_k[d], color="C0", alpha=0.3, label="frank's ±3σ")
a.plot(sol.r[d], sol.mean[d] / t_k[d] - 1, "C0o-", ms=3, label="frank")
a.plot(sol.r[d], sol_nf.mean[d] / t_k[d] - 1, "C2--", label="frank, noise-free axisymmetric truth")
a.plot(sol.r[d], I_blind[d] / t_k[d] - 1, "C3x", ms=5, label="sgdisc.blind")
a.axhline(0, c="k", lw=0.5)
for r0 in (0.3, 0.5, 0.7):
    a.axvline(sol.r[np.argmin(np.abs(sol.r - r0))], c="0.7", lw=0.5, ls=":")
a.set(xlabel="r [arcsec]", ylabel="I / I_true − 1", ylim=(-0.2, 0.2), title="relative to the truth (dotted: the checked radii)")
a.title.set_fontsize(9); a.legend(fontsize=7)
fig.tight_layout()
fig_profile = fig"""),
        md("""## 6. The residual visibilities, imaged

R = V − V_frank (frank's `predict` puts the model back at the fitted centre), imaged as the
observation was (Briggs 0.5, the same cell, 2× the model's field) and CLEANed with sgdisc's
Högbom CLEAN (major cycles from the residual visibilities) inside a 1.2″ mask to 2× the thermal RMS,
then restored with the beam fitted to the PSF. σ is the robust RMS of the restored residual
map *off-source*: outside the mask grown by a beam, inside the primary beam (`noise_image`).
For comparison, the noise-free spiral alone — the sky model minus its azimuthal average, through
the same uv coverage and imaging — shows where the arms are."""),
        code("""N_IMG, dx = 2 * n, pix * ARCSEC
R = V - sol.predict(u, v)
wi = ouv.imaging_weights(u, v, vt.sigma, "briggs:0.5", N_IMG, dx)
sigma_thermal = float(np.sqrt(np.sum(np.asarray(wi) ** 2 * vt.sigma ** 2)) / np.sum(wi))   # Jy/beam
psf = np.asarray(ouv.dirty_beam(wi, u, v, 2 * N_IMG, dx))
beam = fit_psf(psf[N_IMG - 32: N_IMG + 32, N_IMG - 32: N_IMG + 32], pix)
mask = circular_mask((N_IMG, N_IMG), 1.2 / pix)

def residual_fn(model):                                   # exact major cycle: dirty image of R - V(model)
    return ouv.dirty_image(R - ouv.visibilities_nufft(model, u, v, dx), wi, u, v, N_IMG, dx)

t0 = time.perf_counter()
cr = clean(residual_fn(np.zeros((N_IMG, N_IMG))), psf, mask, 2 * sigma_thermal, residual_fn=residual_fn)
res_img = np.asarray(restore(cr.model, cr.residual, beam, pix))
print(f"CLEAN of the residual: {cr.iterations} components, {cr.n_major_cycles} major cycles, "
      f"{cr.stop_reason}, {time.perf_counter() - t0:.1f} s")
region = noise_image.off_source_region((N_IMG, N_IMG), mask, beam, pix, vt.freq_ghz)
sigma = noise_image.sigma_image(res_img, region)
# the spiral alone, noise-free, through the same coverage and weights (dirty, restored only for display)
V_sp = np.asarray(ouv.visibilities_nufft(sky_pb - sky_axi, u, v, dx))
sp_img = np.asarray(ouv.dirty_image(V_sp, wi, u, v, N_IMG, dx))
on = circular_mask((N_IMG, N_IMG), 1.0 / pix)
rho = np.corrcoef(res_img[on], sp_img[on])[0, 1]
frac3 = np.mean(np.abs(res_img[on]) > 3 * sigma)
print(f"thermal RMS {sigma_thermal * 1e6:.0f} uJy/beam; residual map off-source {sigma * 1e6:.0f} uJy/beam "
      f"({sigma / sigma_thermal:.2f} x thermal); on the disc (r < 1\\") RMS {res_img[on].std() * 1e6:.0f} uJy/beam "
      f"= {res_img[on].std() / sigma:.1f} sigma, {100 * frac3:.0f} % of its pixels beyond ±3 sigma")
print(f"correlation of the residual map with the noise-free spiral: {rho:.2f}")
print("spirals visible in the residual map:", "yes" if rho > 0.5 and frac3 > 0.05 else "no")
# The off-source noise is the thermal noise the UVFITS weights predict: measured 1.13 x (the CLEANed residual's
# faint sidelobes), +- 4 % from the ~500 beams off-source; weights off by a factor 2 would give 0.80 or 1.6.
# And the residual is the spiral (a wrong centre leaves a dipole: correlation 0.03, and the geometry check fails).
assert 0.9 < sigma / sigma_thermal < 1.3 and rho > 0.5"""),
        code("""from matplotlib.patches import Ellipse
from sgdisc.observe import read_image

def extent(npx):                                          # [Dec, RA] pixels, phase centre at npx//2, RA to the left
    h = npx // 2
    return np.array([h + 0.5, -(npx - h) + 0.5, -h - 0.5, npx - h - 0.5]) * pix

obs_img = np.squeeze(read_image(os.path.join(run_dir, "obs_220GHz.fits"))[0])   # what sgdisc run imaged
fig, ax = plt.subplots(1, 3, figsize=(13, 4))
panels = ((obs_img * 1e3, "the observation (sgdisc run, CLEANed) [mJy/beam]", None),
          (res_img / sigma, "V − frank, CLEANed [σ]; contours ±3σ", 8),
          (sp_img / sigma, "the noise-free spiral alone [σ]; the same contours", 8))
for a, (img, title, vmax) in zip(ax, panels):
    if vmax is None:
        im = a.imshow(img, origin="lower", extent=extent(img.shape[0]), cmap="inferno")
    else:
        im = a.imshow(img, origin="lower", extent=extent(img.shape[0]), cmap="RdBu_r", vmin=-vmax, vmax=vmax)
        a.contour(res_img / sigma, levels=[-3, 3], colors=["navy", "darkred"], linewidths=0.8,
                  extent=extent(N_IMG), origin="lower")
    a.set_title(title, fontsize=8)
    a.set(xlabel="ΔRA [arcsec]", ylabel="ΔDec [arcsec]", xlim=(1.5, -1.5), ylim=(-1.5, 1.5))
    fig.colorbar(im, ax=a, shrink=0.85)
ax[1].add_patch(Ellipse((1.2, -1.2), beam.bmin, beam.bmaj, angle=-beam.bpa, fc="none", ec="k"))
fig.tight_layout()
fig_resid = fig
out = os.environ.get("SGDISC_TUTORIAL_FIGURES")   # experiments/make_tutorials.py --figures sets it to figures/
if out:
    fig_profile.savefig(os.path.join(out, "tutorial_frank_profile.png"), dpi=110)
    fig_resid.savefig(os.path.join(out, "tutorial_frank_residual.png"), dpi=110)
    print("wrote the figures to", out)"""),
        md("""## What it shows

* frank recovers the disc's flux to a fraction of a per cent and its profile to a few per cent
  at the radii the beam resolves; where it differs from the truth by more than its error bars,
  it agrees with frank's fit to the noise-free axisymmetric truth: the limit is the resolution
  (the unresolved central peak, the sharp edge at 1″, and the ringing they cause), not noise.
  sgdisc's own frank-style fit (`sgdisc.blind`) gives the same profile.
* The residual map, V − frank imaged and CLEANed, has close to thermal noise off-source and the
  spiral on the disc: ±3σ contours trace all six arms, matching the noise-free spiral pattern. This
  is the residual that `sgdisc.blind`'s search projects onto its log-spiral templates (docs/detect.md,
  "Blind detection").
* When this tutorial was written (seed 1): frank's flux 2.3155 Jy against 2.3154 Jy in the sky model;
  the profile within 1–3 % of the truth at 0.3–0.7″ and within 0.5σ of frank on the noise-free
  truth; sgdisc.blind within 2.5 % of the peak of frank; the residual map's off-source RMS
  67 µJy/beam against 59 µJy/beam thermal (1.13×), 3.3σ RMS on the disc with 28 % of its pixels
  beyond ±3σ, correlation 0.94 with the noise-free spiral: **the spirals are visible**. About 40 s
  on a loaded 2-core machine, half of it `sgdisc run`.
* To see where the arms fade, make the scene harder (`distance_pc = 140`, `time_s = 60`, a compact
  array) and rerun; the blind search (`detect.blind = true`) then says how significant what is left is.
* frank's formal uncertainties hold for the noise alone; they know nothing of the resolution limit,
  and on real data (calibration errors, a wrong geometry) they are lower bounds.

The figures as `experiments/make_tutorials.py --figures` writes them:

![frank's profile against the truth](../figures/tutorial_frank_profile.png)
![the residual map](../figures/tutorial_frank_residual.png)"""),
    ]
    return nb


def main():
    os.makedirs(OUT, exist_ok=True)
    for name, make in (("01_disc_and_spirals.ipynb", disc_and_spirals),
                       ("02_alma_image_and_detectability.ipynb", alma_image_and_detectability),
                       ("03_a_fit.ipynb", a_fit),
                       ("04_frank_residuals.ipynb", frank_residuals)):
        path = os.path.join(OUT, name)
        nb = make()
        for i, cell in enumerate(nb.cells):  # stable ids: regenerating does not churn the files
            cell["id"] = f"cell-{i:02d}"
        nbf.write(nb, path)
        print("wrote", os.path.relpath(path))
    if "--figures" in sys.argv[1:]:
        write_figures()


def write_figures():
    """Execute 04_frank_residuals.ipynb with SGDISC_TUTORIAL_FIGURES = figures/ (the notebook saves its
    two PNGs there when the variable is set; the test suite runs it without)."""
    import nbclient

    root = os.path.join(HERE, "..")
    figs = os.path.join(root, "figures")
    os.makedirs(figs, exist_ok=True)
    os.environ["SGDISC_TUTORIAL_FIGURES"] = os.path.abspath(figs)
    nb = nbf.read(os.path.join(OUT, "04_frank_residuals.ipynb"), as_version=4)
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": root}}).execute()
    for cell in nb.cells:  # the numbers the notebook printed
        for o in cell.get("outputs", []):
            if o.get("output_type") == "stream" and o.get("name") == "stdout":
                print(o["text"], end="")
    print("wrote figures/tutorial_frank_profile.png, figures/tutorial_frank_residual.png")


if __name__ == "__main__":
    main()
