"""Write the tutorial notebooks in docs/tutorials/ (unexecuted; tests/test_notebooks.py executes them).

    python3 experiments/make_tutorials.py
"""

import os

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
        code("import numpy as np\nimport matplotlib\nmatplotlib.use('Agg')\nimport matplotlib.pyplot as plt\n"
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


def main():
    os.makedirs(OUT, exist_ok=True)
    path = os.path.join(OUT, "01_disc_and_spirals.ipynb")
    nbf.write(disc_and_spirals(), path)
    print("wrote", os.path.relpath(path))


if __name__ == "__main__":
    main()
