"""Readers and writers for RADMC-3D 2.0 ASCII input/output files.

Formats follow the RADMC-3D 2.0 manual (Dullemond et al., chapter "Input files"):
``amr_grid.inp`` (regular grids, spherical coordinates only), ``dust_density.inp``,
``dust_temperature.dat``, ``dustkappa_*.inp``, ``dustopac.inp``, ``stars.inp``,
``wavelength_micron.inp``, ``radmc3d.inp`` and ``image.out``.

Axis order: RADMC-3D lists cells with r fastest, then theta, then phi (Fortran order of an
(n_r, n_theta, n_phi) array). sgdisc arrays are (n_r, n_theta, n_phi) in C order, so every
cell list is read and written with ``order="F"``. Multi-species arrays are
(n_species, n_r, n_theta, n_phi); species are the slowest index in the files.

Units are RADMC-3D's (cgs, wavelengths in micron), identical to sgdisc's internal cgs.

Binary files (RADMC-3D 2.0 manual, chapter "Binary I/O files", manual/sphinx/binaryio.rst of
dullemond/radmc3d-2.0): a cell field named ``*.binp`` (input, e.g. ``dust_density.binp``) or
``*.bdat`` (e.g. ``dust_temperature.bdat``) is C-style stream binary (little-endian, as gfortran
writes on x86) with the ASCII file's numbers and one more: ``<int8 iformat=1> <int8 precis>
<int8 nrcells> <int8 nrspec>`` then the nrcells x nrspec values as float64 (precis = 8) or float32
(precis = 4), in the ASCII order (r fastest, species slowest); the data start at byte 33.
``amr_grid`` stays ASCII here. A binary image ``image.bout`` (``writeimage_unformatted = 1``) is
read as RADMC-3D's own Python reader (radmc3dPy ``image.readImage(binary=True)``) reads it:
``<int8 iformat=1> <int8 nx> <int8 ny> <int8 nlam> <dbl8 pixsize_x> <dbl8 pixsize_y>
<dbl8 lambda[nlam]>`` then the intensities as float64, x fastest; the reader also accepts the
variant with a precision integer after iformat (the cell-file rule), told apart by the file size.
The writers choose the format from the file name's extension.
"""

from __future__ import annotations

import os

import numpy as np

from .grid import SphericalGrid

__all__ = [
    "write_amr_grid", "read_amr_grid",
    "write_dust_density", "read_dust_density",
    "write_dust_temperature", "read_dust_temperature",
    "write_dustkappa", "read_dustkappa",
    "write_dustopac", "read_dustopac",
    "write_stars", "read_stars",
    "write_wavelength_micron", "read_wavelength_micron",
    "write_radmc3d_inp", "read_radmc3d_inp",
    "read_image", "write_image", "image_to_jy_per_pixel",
]

_COORD_SPHERICAL = 100  # RADMC-3D coordsystem code: 100 <= code < 200 is spherical


def _tokens(path) -> list[str]:
    """All whitespace-separated tokens of a file, '#' comments removed."""
    out = []
    with _open(path) as fh:
        for line in fh:
            line = line.split("#", 1)[0]
            out.extend(line.split())
    return out


def _open(path):
    """Open a text file for reading; ``*.gz`` files are decompressed transparently."""
    if os.fspath(path).endswith(".gz"):
        import gzip
        return gzip.open(path, "rt")
    return open(path)


def _fmt(x: float) -> str:
    return f"{float(x):.16e}"


def _check_path(path):
    d = os.path.dirname(os.fspath(path))
    if d and not os.path.isdir(d):
        raise ValueError(f"path: directory {d!r} does not exist")


# ----------------------------------------------------------------------------- grid
def write_amr_grid(path, grid: SphericalGrid) -> None:
    """Write a regular spherical ``amr_grid.inp`` (iformat 1, grid style 0, coordsystem 100)."""
    _check_path(path)
    n_r, n_t, n_p = grid.shape
    incl = (1 if n_r > 1 else 0, 1 if n_t > 1 else 0, 1 if n_p > 1 else 0)
    lines = ["1", "0", str(_COORD_SPHERICAL), "0", f"{incl[0]} {incl[1]} {incl[2]}", f"{n_r} {n_t} {n_p}"]
    for w in (grid.r_walls, grid.theta_walls, grid.phi_walls):
        lines.extend(_fmt(x) for x in w)
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


def read_amr_grid(path) -> SphericalGrid:
    """Read a regular spherical ``amr_grid.inp``; ``mirror=True`` when the last theta wall is pi/2."""
    tok = _tokens(path)
    iformat, style, coord = int(tok[0]), int(tok[1]), int(tok[2])
    if iformat != 1:
        raise ValueError(f"{path}: amr_grid iformat {iformat} not supported (need 1)")
    if style != 0:
        raise ValueError(f"{path}: only regular grids (grid style 0) are supported, got {style}")
    if not (100 <= coord < 200):
        raise ValueError(f"{path}: only spherical coordinates (coordsystem 100-199) are supported, got {coord}")
    # tok[3] gridinfo, tok[4:7] incl_x/y/z
    n_r, n_t, n_p = int(tok[7]), int(tok[8]), int(tok[9])
    vals = np.array(tok[10:10 + n_r + n_t + n_p + 3], dtype=np.float64)
    if vals.size != n_r + n_t + n_p + 3:
        raise ValueError(f"{path}: truncated file (expected {n_r + n_t + n_p + 3} walls)")
    r_w = vals[: n_r + 1]
    t_w = vals[n_r + 1: n_r + n_t + 2]
    p_w = vals[n_r + n_t + 2:]
    mirror = bool(abs(t_w[-1] - np.pi / 2) < 1e-10)
    return SphericalGrid(r_w, t_w, p_w, mirror=mirror)


# ------------------------------------------------------------------ cell scalar fields
_BINARY_FIELD_EXT = (".binp", ".bdat", ".bout")


def _is_binary(path, exts=_BINARY_FIELD_EXT) -> bool:
    return os.fspath(path).lower().endswith(exts)


def _precision_dtype(precision) -> np.dtype:
    if precision not in (4, 8):
        raise ValueError(f"precision must be 4 (float32) or 8 (float64) bytes, got {precision!r}")
    return np.dtype("<f8") if precision == 8 else np.dtype("<f4")


def _write_cell_field_binary(path, flat, n_cells, n_spec, precision) -> None:
    dt = _precision_dtype(precision)
    with open(path, "wb") as fh:
        np.array([1, precision, n_cells, n_spec], "<i8").tofile(fh)
        flat.astype(dt).tofile(fh)


def _read_cell_field_binary(path):
    """-> (n_cells, n_spec, flat float64 data) of a ``.binp``/``.bdat`` cell field."""
    with open(path, "rb") as fh:
        head = np.fromfile(fh, "<i8", count=4)
        if head.size < 4:
            raise ValueError(f"{path}: truncated binary header (need 4 x int64)")
        iformat, precision, n_cells, n_spec = (int(x) for x in head)
        if iformat != 1:
            raise ValueError(f"{path}: binary iformat {iformat} not supported (need 1)")
        dt = _precision_dtype(precision)
        data = np.fromfile(fh, dt, count=n_cells * n_spec + 1)
    if data.size != n_cells * n_spec:
        raise ValueError(f"{path}: expected {n_cells * n_spec} values of {precision} bytes, found {data.size}")
    return n_cells, n_spec, data.astype(np.float64)


def _write_cell_field(path, arr, name: str, precision: int = 8) -> None:
    _check_path(path)
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim == 3:
        arr = arr[None]
    if arr.ndim != 4:
        raise ValueError(f"{name} must have shape (n_species, n_r, n_theta, n_phi) or (n_r, n_theta, n_phi), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    n_spec = arr.shape[0]
    n_cells = int(np.prod(arr.shape[1:]))
    flat = np.concatenate([arr[i].ravel(order="F") for i in range(n_spec)])
    if _is_binary(path):
        _write_cell_field_binary(path, flat, n_cells, n_spec, precision)
        return
    with open(path, "w") as fh:
        fh.write(f"1\n{n_cells}\n{n_spec}\n")
        np.savetxt(fh, flat, fmt="%.16e")


def _read_cell_field(path, grid: SphericalGrid) -> np.ndarray:
    if _is_binary(path):
        n_cells, n_spec, data = _read_cell_field_binary(path)
        iformat = 1
    else:
        with _open(path) as fh:
            iformat = int(fh.readline().split()[0])
            n_cells = int(fh.readline().split()[0])
            n_spec = int(fh.readline().split()[0])
            data = np.array(fh.read().split(), dtype=np.float64)
    if iformat != 1:
        raise ValueError(f"{path}: iformat {iformat} not supported (need 1, ASCII)")
    if grid is not None and n_cells != grid.n_cells:
        raise ValueError(f"{path}: {n_cells} cells but the grid has {grid.n_cells}")
    if data.size != n_cells * n_spec:
        raise ValueError(f"{path}: expected {n_cells * n_spec} values, found {data.size}")
    shape = grid.shape
    return np.stack([data[i * n_cells:(i + 1) * n_cells].reshape(shape, order="F") for i in range(n_spec)])


def write_dust_density(path, rho, precision: int = 8) -> None:
    """Write ``dust_density.inp`` (ASCII) or ``dust_density.binp`` (binary, ``precision`` 8 or 4
    bytes per value): rho [g cm^-3], shape (n_species, n_r, n_theta, n_phi)."""
    _write_cell_field(path, rho, "rho", precision)


def read_dust_density(path, grid: SphericalGrid) -> np.ndarray:
    """Read ``dust_density.inp`` or ``.binp`` -> (n_species, n_r, n_theta, n_phi) [g cm^-3]."""
    return _read_cell_field(path, grid)


def write_dust_temperature(path, T, precision: int = 8) -> None:
    """Write ``dust_temperature.dat`` (ASCII) or ``dust_temperature.bdat`` (binary, ``precision``
    8 or 4 bytes): T [K], shape (n_species, n_r, n_theta, n_phi)."""
    _write_cell_field(path, T, "T", precision)


def read_dust_temperature(path, grid: SphericalGrid) -> np.ndarray:
    """Read ``dust_temperature.dat`` or ``.bdat`` -> (n_species, n_r, n_theta, n_phi) [K]."""
    return _read_cell_field(path, grid)


# --------------------------------------------------------------------------- opacities
def write_dustkappa(path, lam_um, kabs, ksca=None, g=None, header: str | None = None) -> None:
    """Write ``dustkappa_<name>.inp`` (iformat 1, 2 or 3 depending on which columns are given).

    kabs, ksca [cm^2 per g of dust], g = <cos theta> (Henyey-Greenstein asymmetry).
    """
    _check_path(path)
    lam = np.asarray(lam_um, dtype=np.float64)
    cols = [lam, np.asarray(kabs, dtype=np.float64)]
    if g is not None and ksca is None:
        raise ValueError("g: an asymmetry parameter needs ksca too")
    if ksca is not None:
        cols.append(np.asarray(ksca, dtype=np.float64))
    if g is not None:
        cols.append(np.asarray(g, dtype=np.float64))
    for c in cols[1:]:
        if c.shape != lam.shape:
            raise ValueError("kabs/ksca/g must have the same shape as lam_um")
    if lam.ndim != 1 or not np.all(np.diff(lam) > 0):
        raise ValueError("lam_um must be strictly increasing 1D")
    iformat = len(cols) - 1
    with open(path, "w") as fh:
        if header:
            for line in header.splitlines():
                fh.write(f"# {line}\n")
        fh.write(f"{iformat}\n{lam.size}\n")
        np.savetxt(fh, np.column_stack(cols), fmt="%.9e")


def read_dustkappa(path) -> dict:
    """Read ``dustkappa_*.inp`` -> dict(lam_um, kabs, ksca, g); missing columns are zeros."""
    tok = _tokens(path)
    iformat, n = int(tok[0]), int(tok[1])
    if iformat not in (1, 2, 3):
        raise ValueError(f"{path}: dustkappa iformat {iformat} not supported")
    ncol = iformat + 1
    data = np.array(tok[2:2 + n * ncol], dtype=np.float64).reshape(n, ncol)
    out = {"lam_um": data[:, 0], "kabs": data[:, 1],
           "ksca": data[:, 2] if ncol > 2 else np.zeros(n),
           "g": data[:, 3] if ncol > 3 else np.zeros(n)}
    return out


def write_dustopac(path, names) -> None:
    """Write ``dustopac.inp`` listing thermal species read from ``dustkappa_<name>.inp``."""
    _check_path(path)
    names = list(names)
    lines = ["2               Format number of this file",
             f"{len(names)}               Nr of dust species",
             "=" * 76]
    for nm in names:
        lines += ["1               Way in which this dust species is read",
                  "0               0=Thermal grain",
                  f"{nm}        Extension of name of dustkappa_***.inp file",
                  "-" * 76]
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


def read_dustopac(path) -> list[str]:
    """Read ``dustopac.inp`` -> list of species name extensions."""
    with open(path) as fh:
        lines = [ln.split()[0] for ln in fh if ln.strip() and not ln.lstrip()[0] in "=-#"]
    n = int(lines[1])
    names = []
    for i in range(n):
        how, _kind, name = lines[2 + 3 * i: 5 + 3 * i]
        if int(how) != 1:
            raise ValueError(f"{path}: species {name}: only input style 1 (dustkappa_*.inp) supported")
        names.append(name)
    return names


# ------------------------------------------------------------------------------- stars
def write_stars(path, rstar_cm, mstar_g, lam_um, teff_k, pos_cm=(0.0, 0.0, 0.0)) -> None:
    """Write a single blackbody star to ``stars.inp`` (iformat 2; spectrum given as -T_eff)."""
    _check_path(path)
    lam = np.asarray(lam_um, dtype=np.float64)
    x, y, z = (float(p) for p in pos_cm)
    with open(path, "w") as fh:
        fh.write(f"2\n1 {lam.size}\n\n")
        fh.write(f"{_fmt(rstar_cm)} {_fmt(mstar_g)} {_fmt(x)} {_fmt(y)} {_fmt(z)}\n\n")
        np.savetxt(fh, lam, fmt="%.9e")
        fh.write(f"\n{-float(teff_k):.9e}\n")


def read_stars(path) -> dict:
    """Read ``stars.inp`` (iformat 2) -> dict(rstar_cm, mstar_g, pos_cm, lam_um, teff_k, flux_1pc).

    Arrays have a leading star axis. ``teff_k`` is the blackbody temperature when the spectrum
    was given as -T_eff (else NaN, and ``flux_1pc`` [erg s^-1 cm^-2 Hz^-1 at 1 pc] is filled).
    """
    tok = _tokens(path)
    if int(tok[0]) != 2:
        raise ValueError(f"{path}: stars.inp iformat {tok[0]} not supported (need 2)")
    nstar, nlam = int(tok[1]), int(tok[2])
    k = 3
    rs, ms, pos = [], [], []
    for _ in range(nstar):
        v = [float(t) for t in tok[k:k + 5]]
        k += 5
        rs.append(v[0]); ms.append(v[1]); pos.append(v[2:5])
    lam = np.array(tok[k:k + nlam], dtype=np.float64)
    k += nlam
    teff = np.full(nstar, np.nan)
    flux = np.zeros((nstar, nlam))
    for i in range(nstar):
        first = float(tok[k])
        if first < 0:
            teff[i] = -first
            k += 1
        else:
            flux[i] = np.array(tok[k:k + nlam], dtype=np.float64)
            k += nlam
    return {"rstar_cm": np.array(rs), "mstar_g": np.array(ms), "pos_cm": np.array(pos),
            "lam_um": lam, "teff_k": teff, "flux_1pc": flux}


# ----------------------------------------------------------------- wavelengths, options
def write_wavelength_micron(path, lam_um) -> None:
    """Write ``wavelength_micron.inp`` (number of points, then lambda [micron])."""
    _check_path(path)
    lam = np.asarray(lam_um, dtype=np.float64)
    with open(path, "w") as fh:
        fh.write(f"{lam.size}\n")
        np.savetxt(fh, lam, fmt="%.9e")


def read_wavelength_micron(path) -> np.ndarray:
    tok = _tokens(path)
    n = int(tok[0])
    return np.array(tok[1:1 + n], dtype=np.float64)


def write_radmc3d_inp(path, options: dict) -> None:
    """Write ``radmc3d.inp`` as ``key = value`` lines (ints written without a decimal point)."""
    _check_path(path)
    with open(path, "w") as fh:
        for k, v in options.items():
            if isinstance(v, bool):
                v = int(v)
            if isinstance(v, float) and v.is_integer() and abs(v) < 1e15:
                v = int(v)
            fh.write(f"{k} = {v}\n")


def read_radmc3d_inp(path) -> dict:
    out = {}
    with open(path) as fh:
        for line in fh:
            line = line.split("#", 1)[0].strip()
            if "=" not in line:
                continue
            k, v = (s.strip() for s in line.split("=", 1))
            try:
                out[k] = int(v)
            except ValueError:
                try:
                    out[k] = float(v)
                except ValueError:
                    out[k] = v
    return out


# ------------------------------------------------------------------------------ images
def _read_image_binary(path) -> dict:
    """``image.bout``: radmc3dPy's layout (4 int64, 2 + nlam float64, float64 data) or the one with
    a precision integer after iformat (5 int64, 2 + nlam float64, data of that precision)."""
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        head = np.fromfile(fh, "<i8", count=5)
    if head.size < 4:
        raise ValueError(f"{path}: truncated binary image header")
    if int(head[0]) != 1:
        raise ValueError(f"{path}: image iformat {int(head[0])} not supported (need 1; 3 = Stokes is not read)")
    nx, ny, nlam = (int(x) for x in head[1:4])
    layouts = [(4, 8, nx, ny, nlam)]  # (header ints, bytes per value, nx, ny, nlam)
    if head.size == 5 and int(head[1]) in (4, 8):
        layouts.append((5, int(head[1]), int(head[2]), int(head[3]), int(head[4])))
    for n_int, prec, nx, ny, nlam in layouts:
        if min(nx, ny, nlam) > 0 and size == 8 * n_int + 8 * (2 + nlam) + prec * nx * ny * nlam:
            break
    else:
        raise ValueError(f"{path}: file size {size} B matches no binary image layout (truncated?)")
    with open(path, "rb") as fh:
        fh.seek(8 * n_int)
        meta = np.fromfile(fh, "<f8", count=2 + nlam)
        data = np.fromfile(fh, _precision_dtype(prec), count=nx * ny * nlam).astype(np.float64)
    return {"nx": nx, "ny": ny, "nlam": nlam, "pixsize_x_cm": float(meta[0]), "pixsize_y_cm": float(meta[1]),
            "lam_um": meta[2:], "intensity": data.reshape(nlam, ny, nx)}


def read_image(path) -> dict:
    """Read a RADMC-3D ``image.out`` (iformat 1, observer at infinity) or binary ``image.bout``.

    Returns dict(nx, ny, nlam, pixsize_x_cm, pixsize_y_cm, lam_um, intensity) with
    ``intensity`` [erg s^-1 cm^-2 Hz^-1 sr^-1] shaped (nlam, ny, nx) (file order: x fastest).
    """
    if _is_binary(path, (".bout",)):
        return _read_image_binary(path)
    tok = _tokens(path)
    iformat = int(tok[0])
    if iformat != 1:
        raise ValueError(f"{path}: image iformat {iformat} not supported (need 1)")
    nx, ny, nlam = int(tok[1]), int(tok[2]), int(tok[3])
    psx, psy = float(tok[4]), float(tok[5])
    lam = np.array(tok[6:6 + nlam], dtype=np.float64)
    data = np.array(tok[6 + nlam:6 + nlam + nx * ny * nlam], dtype=np.float64)
    if data.size != nx * ny * nlam:
        raise ValueError(f"{path}: truncated image")
    return {"nx": nx, "ny": ny, "nlam": nlam, "pixsize_x_cm": psx, "pixsize_y_cm": psy,
            "lam_um": lam, "intensity": data.reshape(nlam, ny, nx)}


def write_image(path, intensity, pixsize_x_cm, pixsize_y_cm, lam_um) -> None:
    """Write ``image.out`` (iformat 1) or, for a ``.bout`` name, the binary image (radmc3dPy's
    layout, float64) from intensity (nlam, ny, nx) [erg s^-1 cm^-2 Hz^-1 sr^-1]."""
    _check_path(path)
    I = np.asarray(intensity, dtype=np.float64)
    if I.ndim == 2:
        I = I[None]
    nlam, ny, nx = I.shape
    lam = np.atleast_1d(np.asarray(lam_um, dtype=np.float64))
    if lam.size != nlam:
        raise ValueError("lam_um must have one entry per image plane")
    if _is_binary(path, (".bout",)):
        with open(path, "wb") as fh:
            np.array([1, nx, ny, nlam], "<i8").tofile(fh)
            np.concatenate([[float(pixsize_x_cm), float(pixsize_y_cm)], lam]).astype("<f8").tofile(fh)
            I.astype("<f8").tofile(fh)
        return
    with open(path, "w") as fh:
        fh.write(f"1\n{nx} {ny}\n{nlam}\n{_fmt(pixsize_x_cm)} {_fmt(pixsize_y_cm)}\n")
        np.savetxt(fh, lam, fmt="%.14e")
        fh.write("\n")
        np.savetxt(fh, I.reshape(-1), fmt="%.16e")


def image_to_jy_per_pixel(image: dict, distance_cm: float) -> np.ndarray:
    """Jy/pixel at distance d from an ``read_image`` dict: F = I * (dx dy / d^2) / 1e-23."""
    from .constants import JY
    omega = image["pixsize_x_cm"] * image["pixsize_y_cm"] / distance_cm**2
    return image["intensity"] * omega / JY
