"""Parameter scans: a grid over (Mdot, R_out, T_irr, M*, m, a_max, trapping, frequency, distance),
evaluated in chunks by a serial, local-process or Dask backend, written to HDF5 chunk by chunk.

Three pieces, each replaceable:

* **Parameters** (``PARAMETERS``, :func:`register_parameter`): the names a grid axis or a fixed
  value may use, each with a unit, a type and a check. Built in: ``mdot_msun_yr``, ``r_out_au``,
  ``t_irr_k``, ``mstar_msun``, ``r_in_au``, ``alpha_visc``, ``m``, ``a_max_um``, ``trapping``,
  ``freq_ghz``, ``distance_pc``.
* **Quantity sets** (:class:`QuantitySet`, :func:`register_quantity_set`): a pure function from a
  batch of grid points (dict of 1D arrays, one per parameter) and the set's options to a dict of
  named 1D arrays plus an int status array, with the names, units and dtypes declared. Built in:
  ``disc`` (one ``solve_disc_cgs`` call per chunk). Later stages register theirs the same way,
  from their own module (listed in ``[scan] plugins`` or exposed through the entry-point group
  ``sgdisc.quantity_sets``); nothing here changes.
* **Execution** (:func:`run_scan`): the flattened grid (C order over the axes, in the order the
  config lists them) is cut into fixed chunks of ``chunk_size`` points; chunk k is always the same
  points, padded to the same batch size, so a point's result does not depend on the backend, on
  the order chunks finish, or on whether the scan was resumed. The main process alone writes the
  file, one chunk at a time (open, write, mark ``done``, close), so a killed scan loses at most the
  chunks in flight.

A config is TOML (see ``examples/scan_disc.toml`` and ``docs/scan.md``)::

    [scan]
    quantities = ["disc"]
    chunk_size = 64
    [axes]
    mdot_msun_yr = { log_min = -8.0, log_max = -6.0, n = 32 }
    r_out_au = { min = 25.0, max = 300.0, n = 32 }
    t_irr_k = [0.0, 10.0, 30.0]
    [fixed]
    mstar_msun = 1.0
    [disc]
    preset = "physical"
"""

from __future__ import annotations

import concurrent.futures as _cf
from concurrent.futures.process import BrokenProcessPool
import dataclasses
import functools
import importlib
import json
import logging
import math
import multiprocessing
import os
import sys
import time
import tomllib
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import numpy as np

__all__ = [
    "Parameter", "Quantity", "QuantitySet", "ScanConfig", "ScanReport", "ScanData",
    "PARAMETERS", "register_parameter", "register_quantity_set", "get_quantity_set", "quantity_sets",
    "load_config", "config_to_toml", "run_scan", "read_scan", "vmapped",
    "STATUS_NOT_COMPUTED", "STATUS_EXCEPTION", "STATUS_INVALID_INPUT", "BACKENDS",
]

log = logging.getLogger("sgdisc.scan")

FORMAT = "sgdisc-scan"
FORMAT_VERSION = 1
BACKENDS = ("serial", "local", "dask")
ENTRY_POINT_GROUP = "sgdisc.quantity_sets"
# built-in sets whose modules import this one (so it cannot import them): imported when first asked for
BUILTIN_SET_MODULES = {"detect": "sgdisc.detect_scan"}

# --- status codes common to every quantity set (a set's own codes are >= 0; 0 = ok) ---
STATUS_NOT_COMPUTED = -1  # fill value: the point has not been computed yet (done is False)
STATUS_EXCEPTION = -2  # the set's function raised for this point (message in the log / report)
STATUS_INVALID_INPUT = -3  # the parameters of this point are outside the set's domain (e.g. r_out <= r_in)
COMMON_STATUS = {
    STATUS_NOT_COMPUTED: "not-computed",
    STATUS_EXCEPTION: "exception",
    STATUS_INVALID_INPUT: "invalid-input",
}


# =============================================================================================
# Parameters
# =============================================================================================


@dataclasses.dataclass(frozen=True)
class Parameter:
    """A scannable parameter: name (with its unit in the name), unit string, kind
    ('float', 'int' or 'bool'), lower bound (``minimum``, inclusive unless ``exclusive``), default
    (None: required by the sets that read it) and a one-line description."""

    name: str
    unit: str
    kind: str = "float"
    minimum: float | None = None
    exclusive: bool = False
    default: Any = None
    description: str = ""

    def __post_init__(self):
        if self.kind not in ("float", "int", "bool"):
            raise ValueError(f"Parameter {self.name}: kind must be 'float', 'int' or 'bool'")

    @property
    def dtype(self) -> np.dtype:
        return np.dtype({"float": np.float64, "int": np.int64, "bool": np.bool_}[self.kind])

    def check(self, value, where: str):
        """Validate one TOML value; returns it as a Python float/int/bool."""
        if self.kind == "bool":
            if not isinstance(value, bool):
                raise ValueError(f"{where}: expected true or false, got {value!r}")
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where}: expected a number, got {value!r}")
        if self.kind == "int":
            if isinstance(value, float):
                if not value.is_integer():
                    raise ValueError(f"{where}: expected an integer, got {value!r}")
                value = int(value)
        else:
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f"{where}: must be a finite number, got {value!r}")
        if self.minimum is not None:
            if self.exclusive and not value > self.minimum:
                raise ValueError(f"{where}: must be > {self.minimum:g}, got {value!r}")
            if not self.exclusive and not value >= self.minimum:
                raise ValueError(f"{where}: must be >= {self.minimum:g}, got {value!r}")
        return value


PARAMETERS: dict[str, Parameter] = {}


def register_parameter(param: Parameter, *, replace: bool = False) -> Parameter:
    """Make ``param.name`` usable in ``[axes]`` and ``[fixed]``."""
    if param.name == "index":
        raise ValueError("parameter name 'index' is reserved (the flat grid index)")
    if param.name in PARAMETERS and not replace and PARAMETERS[param.name] != param:
        raise ValueError(f"parameter {param.name!r} is already registered")
    PARAMETERS[param.name] = param
    return param


for _p in (
    Parameter("mdot_msun_yr", "Msun/yr", minimum=0.0, exclusive=True, description="steady accretion rate"),
    Parameter("r_out_au", "au", minimum=0.0, exclusive=True, description="disc outer radius"),
    Parameter("t_irr_k", "K", minimum=0.0, default=0.0, description="external irradiation temperature"),
    Parameter("mstar_msun", "Msun", minimum=0.0, exclusive=True, default=1.0, description="stellar mass"),
    Parameter("r_in_au", "au", minimum=0.0, exclusive=True, default=1.0, description="disc inner radius"),
    Parameter("alpha_visc", "", minimum=0.0, default=0.01, description="non-gravitational viscosity alpha"),
    Parameter("m", "", kind="int", minimum=1, default=10, description="number of spiral arms"),
    Parameter("a_max_um", "um", minimum=0.0, exclusive=True, default=2000.0, description="maximum grain size"),
    Parameter("trapping", "", kind="bool", default=False,
              description="dust trapping in the spiral arms (true) or well-mixed dust (false)"),
    Parameter("freq_ghz", "GHz", minimum=0.0, exclusive=True, default=220.0, description="observing frequency"),
    Parameter("distance_pc", "pc", minimum=0.0, exclusive=True, default=140.0, description="distance"),
):
    register_parameter(_p)


# =============================================================================================
# Quantity sets
# =============================================================================================


@dataclasses.dataclass(frozen=True)
class Quantity:
    """One per-point output: name, unit ('' for dimensionless), numpy dtype string, description.
    Points not (yet) computed, and points whose status is negative, hold ``fill``
    (NaN for floats unless given, False for bools, -1 for ints)."""

    name: str
    unit: str
    dtype: str = "float64"
    description: str = ""
    fill: Any = None

    @property
    def fill_value(self):
        if self.fill is not None:
            return np.asarray(self.fill, dtype=self.dtype)[()]
        kind = np.dtype(self.dtype).kind
        return np.asarray({"f": np.nan, "b": False, "i": -1, "u": 0}[kind], dtype=self.dtype)[()]


@dataclasses.dataclass(frozen=True)
class QuantitySet:
    """A named group of per-point outputs computed together.

    compute(points, options) -> (values, status):
        points  dict parameter name -> 1D numpy array (B,), one entry per name in ``parameters``;
        options dict of the set's options (validated, defaults filled in);
        values  dict quantity name -> array (B,) for every declared quantity;
        status  int array (B,): 0 ok, the set's own codes (``status_codes``) > 0, or the common
                negative codes (``STATUS_INVALID_INPUT`` ...).
    It must be pure: the same points and options give the same numbers.

    vmappable: True if a point's result does not depend on the other points of the batch, so the
        whole chunk (padded to ``chunk_size`` points by repeating its last point) goes in one call
        (a jit/vmap-batched function; see :func:`vmapped`). False: called once per point (B = 1),
        for stages that are not batchable (e.g. with their own Monte Carlo loop).
    needs_index: True to receive ``points["index"]``, the flat (C-order) grid index of each point,
        e.g. to derive a per-point PRNG key ``jax.random.fold_in(jax.random.key(seed), index)``
        that does not depend on the chunking (so resumed and parallel scans stay identical).
    options: option name -> default value (TOML types); ``check_options(dict) -> dict`` may
        validate them further (raise ValueError naming ``<set>.<option>``).
    """

    name: str
    quantities: tuple[Quantity, ...]
    parameters: tuple[str, ...]
    compute: Callable[[Mapping[str, np.ndarray], Mapping[str, Any]], tuple[dict, np.ndarray]]
    vmappable: bool = True
    needs_index: bool = False
    status_codes: Mapping[int, str] = dataclasses.field(default_factory=lambda: {0: "ok"})
    options: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    check_options: Callable[[dict], dict] | None = None
    description: str = ""

    @property
    def all_status_codes(self) -> dict[int, str]:
        return {**COMMON_STATUS, **dict(self.status_codes)}


_SETS: dict[str, QuantitySet] = {}
_SET_MODULES: dict[str, str] = {}  # set name -> module that registered it (workers import it)


def register_quantity_set(qset: QuantitySet, *, replace: bool = False) -> QuantitySet:
    """Register a quantity set under ``qset.name`` (call at import of the module defining it)."""
    for p in qset.parameters:
        if p not in PARAMETERS:
            raise ValueError(f"quantity set {qset.name!r} reads unknown parameter {p!r}; register_parameter it first")
    if qset.name in ("scan", "axes", "fixed") or not qset.name.replace("_", "").isalnum():
        raise ValueError(f"quantity set name {qset.name!r}: must be a plain identifier other than scan, axes, fixed")
    if "index" in qset.parameters:
        raise ValueError(f"quantity set {qset.name!r}: 'index' is reserved (set needs_index=True)")
    names = [q.name for q in qset.quantities]
    if len(set(names)) != len(names) or "status" in names:
        raise ValueError(f"quantity set {qset.name!r}: quantity names must be unique and not 'status'")
    if any(code < 0 for code in qset.status_codes):
        raise ValueError(f"quantity set {qset.name!r}: its own status codes must be >= 0")
    if qset.name in _SETS and not replace and _SETS[qset.name] is not qset:
        raise ValueError(f"quantity set {qset.name!r} is already registered")
    _SETS[qset.name] = qset
    caller = sys._getframe(1).f_globals.get("__name__", "")
    _SET_MODULES[qset.name] = caller if caller and caller not in ("__main__", "__mp_main__") else qset.compute.__module__
    return qset


def quantity_sets() -> dict[str, QuantitySet]:
    """The registered sets (after loading entry points)."""
    _load_entry_points()
    return dict(_SETS)


@functools.lru_cache(maxsize=None)
def _load_entry_points() -> None:
    try:
        from importlib.metadata import entry_points

        eps = entry_points(group=ENTRY_POINT_GROUP)
    except Exception:  # noqa: BLE001 - no metadata (source checkout): no plugins
        return
    for ep in eps:
        try:
            obj = ep.load()
        except Exception as exc:  # noqa: BLE001 - a broken plugin must not break the built-in sets
            log.warning("could not load quantity set entry point %s: %s", ep.name, exc)
            continue
        if isinstance(obj, QuantitySet) and obj.name not in _SETS:
            register_quantity_set(obj)


def get_quantity_set(name: str, plugins: Sequence[str] = ()) -> QuantitySet:
    """Look ``name`` up: registered sets, then the modules in ``plugins`` (imported), then the
    built-in sets of other modules (``BUILTIN_SET_MODULES``), then the ``sgdisc.quantity_sets``
    entry points."""
    if name not in _SETS:
        for mod in plugins:
            _import_plugin(mod)
    if name not in _SETS and name in BUILTIN_SET_MODULES:  # a built-in set defined above this module
        importlib.import_module(BUILTIN_SET_MODULES[name])
    if name not in _SETS:
        _load_entry_points()
    if name not in _SETS:
        raise ValueError(f"scan.quantities: unknown quantity set {name!r} (registered: {', '.join(sorted(_SETS))}; "
                         "a module that registers more can be listed in scan.plugins)")
    return _SETS[name]


def _import_plugin(mod: str) -> None:
    try:
        importlib.import_module(mod)
    except ImportError as exc:
        raise ValueError(f"scan.plugins: cannot import {mod!r} ({exc})") from None


def vmapped(point_fn: Callable) -> Callable:
    """Turn a traceable per-point function ``point_fn(point: dict of scalars, options) ->
    (dict of scalars, status scalar)`` into a batched ``compute`` for a vmappable
    :class:`QuantitySet`: jit(vmap) over the batch, the options passed as static values."""

    @functools.partial(jax.jit, static_argnums=1)
    def batched(points, opts_items):
        opts = dict(opts_items)
        return jax.vmap(lambda p: point_fn(p, opts))(points)

    def compute(points, options):
        items = tuple(sorted((k, _hashable(v)) for k, v in options.items()))
        values, status = batched({k: np.asarray(v) for k, v in points.items()}, items)
        return {k: np.asarray(v) for k, v in values.items()}, np.asarray(status)

    return compute


def _hashable(v):
    return tuple(v) if isinstance(v, list) else v


# --- the built-in 'disc' set -----------------------------------------------------------------

DISC_STATUS_OK = 0
DISC_STATUS_NO_ROOT = 1  # some radius inside the disc has no root (DiscProfile STATUS_NO_ROOT): fields 0 there
DISC_STATUS_NONFINITE = 2  # a quantity came out NaN or infinite
DISC_STATUS_NO_SOLUTION = 3  # no radius has a root: there is no disc at all (sgdisc.disc.solution_report)

_DISC_QUANTITIES = (
    Quantity("disc_mass_msun", "Msun", "float64", "disc mass, int 2 pi r Sigma dr from r_in to the fragmentation radius or r_out"),
    Quantity("q", "", "float64", "disc-to-star mass ratio M_disc/M*"),
    Quantity("fragments", "", "bool", "true where some radius has alpha > alpha_crit (the disc is truncated there)"),
    Quantity("r_frag_au", "au", "float64", "first fragmenting radius; 0 where the disc does not fragment"),
    Quantity("alpha_grav_max", "", "float64", "maximum over radii of alpha_grav (Gammie 2001)"),
    Quantity("spiral_amplitude_max", "", "float64",
             "maximum relative spiral amplitude alpha_grav_max^(1/2) (Cossins et al. 2009; Hall et al. 2016 Eq. 6)"),
    Quantity("irradiated_fraction", "", "float64",
             "fraction of the disc's log-spaced radii (inside the fragmentation radius) that are irradiation-dominated"),
)


@functools.partial(jax.jit, static_argnames=("preset", "n_radii"))
def _disc_chunk(mdot, mstar, t_irr, alpha_visc, r_in, r_out, *, preset, n_radii):
    """Batch (B,) of cgs parameters -> the disc quantities (B,) and status (B,)."""
    import jax.numpy as jnp

    from . import constants as const
    from . import disc as _disc

    prof = _disc.solve_disc_cgs(mdot, mstar, t_irr, alpha_visc, r_in, r_out, preset=preset, n_radii=n_radii)
    m_disc = _disc.disc_mass(prof)
    st = prof.status
    in_disc = (st == _disc.STATUS_OK) | (st == _disc.STATUS_FRAGMENTING) | (st == _disc.STATUS_IRRADIATED)
    n_in = jnp.sum(in_disc, axis=-1)
    n_irr = jnp.sum(st == _disc.STATUS_IRRADIATED, axis=-1)
    a_max = jnp.max(prof.alpha_grav, axis=-1)
    values = dict(
        disc_mass_msun=m_disc / const.M_SUN,
        q=m_disc / prof.mstar,
        fragments=_disc.fragments(prof),
        r_frag_au=_disc.fragmentation_radius(prof) / const.AU,
        alpha_grav_max=a_max,
        spiral_amplitude_max=jnp.sqrt(jnp.maximum(a_max, 0.0)),
        irradiated_fraction=jnp.where(n_in > 0, n_irr / jnp.maximum(n_in, 1), 0.0),
    )
    no_root = jnp.any(st == _disc.STATUS_NO_ROOT, axis=-1)
    finite = jnp.ones_like(no_root)
    for k, v in values.items():
        if v.dtype != jnp.bool_:
            finite = finite & jnp.isfinite(v)
    none = ~_disc.has_solution(prof)
    status = jnp.where(~finite, DISC_STATUS_NONFINITE, jnp.where(
        none, DISC_STATUS_NO_SOLUTION, jnp.where(no_root, DISC_STATUS_NO_ROOT, DISC_STATUS_OK)))
    return values, status.astype(jnp.int32)


def _disc_compute(points, options):
    """The 'disc' quantity set: one batched solve_disc_cgs call for the whole chunk."""
    from . import constants as const

    mdot = np.asarray(points["mdot_msun_yr"], np.float64)
    r_out = np.asarray(points["r_out_au"], np.float64)
    r_in = np.asarray(points["r_in_au"], np.float64)
    invalid = ~(r_out > r_in)
    r_out = np.where(invalid, 2.0 * r_in, r_out)  # any valid disc; these points are flagged below
    values, status = _disc_chunk(
        mdot * const.MSUN_PER_YR, np.asarray(points["mstar_msun"], np.float64) * const.M_SUN,
        np.asarray(points["t_irr_k"], np.float64), np.asarray(points["alpha_visc"], np.float64),
        r_in * const.AU, r_out * const.AU, preset=options["preset"], n_radii=int(options["n_radii"]),
    )
    values = {k: np.asarray(v) for k, v in values.items()}
    status = np.where(invalid, STATUS_INVALID_INPUT, np.asarray(status)).astype(np.int32)
    return values, status


def _disc_check_options(opts: dict) -> dict:
    if opts["preset"] not in ("physical", "hall2016"):
        raise ValueError(f"disc.preset: must be 'physical' or 'hall2016', got {opts['preset']!r}")
    n = opts["n_radii"]
    if isinstance(n, bool) or not isinstance(n, int) or not 2 <= n <= 100000:
        raise ValueError(f"disc.n_radii: must be an integer in [2, 100000], got {n!r}")
    return opts


DISC_SET = register_quantity_set(QuantitySet(
    name="disc",
    quantities=_DISC_QUANTITIES,
    parameters=("mdot_msun_yr", "r_out_au", "t_irr_k", "mstar_msun", "r_in_au", "alpha_visc"),
    compute=_disc_compute,
    vmappable=True,
    status_codes={DISC_STATUS_OK: "ok", DISC_STATUS_NO_ROOT: "no-root", DISC_STATUS_NONFINITE: "non-finite",
                  DISC_STATUS_NO_SOLUTION: "no-solution"},
    options={"preset": "physical", "n_radii": 256},
    check_options=_disc_check_options,
    description="steady Q = 2 disc (sgdisc.solve_disc): mass, fragmentation, spiral amplitude, irradiation",
))


# =============================================================================================
# Config
# =============================================================================================

_SCAN_KEYS = {"quantities": ["disc"], "chunk_size": 64, "plugins": []}


@dataclasses.dataclass(frozen=True)
class Axis:
    """One grid axis: the parameter, its values (1D numpy array of the parameter's dtype) and
    the spec it came from (an explicit list, or a dict with log_min/log_max/n or min/max/n)."""

    name: str
    values: np.ndarray
    spec: Any

    @property
    def param(self) -> Parameter:
        return PARAMETERS[self.name]


@dataclasses.dataclass(frozen=True)
class ScanConfig:
    """A validated scan config. ``toml`` is its canonical text (defaults filled in): what is
    stored in the HDF5 file and compared on resume."""

    quantities: tuple[str, ...]
    chunk_size: int
    plugins: tuple[str, ...]
    axes: tuple[Axis, ...]
    fixed: Mapping[str, Any]
    options: Mapping[str, Mapping[str, Any]]
    toml: str

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(a.values) for a in self.axes)

    @property
    def n_points(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    @property
    def n_chunks(self) -> int:
        return -(-self.n_points // self.chunk_size)

    def sets(self) -> list[QuantitySet]:
        return [get_quantity_set(n, self.plugins) for n in self.quantities]

    def chunk_points(self, k: int) -> dict[str, np.ndarray]:
        """Parameter values of the points of chunk k (flat C-order indices [k C, (k+1) C)), and
        their flat indices under 'index'."""
        a, b = k * self.chunk_size, min((k + 1) * self.chunk_size, self.n_points)
        idx = np.unravel_index(np.arange(a, b), self.shape)
        out = {ax.name: ax.values[i] for ax, i in zip(self.axes, idx)}
        out["index"] = np.arange(a, b, dtype=np.int64)
        for name, v in self.fixed.items():
            out[name] = np.full(b - a, v, dtype=PARAMETERS[name].dtype)
        return out


def _axis_values(name: str, spec) -> tuple[np.ndarray, Any]:
    p = PARAMETERS[name]
    where = f"axes.{name}"
    if isinstance(spec, list):
        if not spec:
            raise ValueError(f"{where}: the list of values is empty")
        vals = [p.check(v, f"{where}[{i}]") for i, v in enumerate(spec)]
        norm = vals
    elif isinstance(spec, dict):
        keys = set(spec)
        if keys == {"log_min", "log_max", "n"}:
            lo_key, hi_key, log = "log_min", "log_max", True
        elif keys == {"min", "max", "n"}:
            lo_key, hi_key, log = "min", "max", False
        else:
            extra = sorted(keys - {"log_min", "log_max", "min", "max", "n"})
            if extra:
                raise ValueError(f"{where}.{extra[0]}: unknown key (use log_min, log_max, n or min, max, n)")
            raise ValueError(f"{where}: give either log_min, log_max, n or min, max, n (got {', '.join(sorted(keys))})")
        if p.kind == "bool":
            raise ValueError(f"{where}: a true/false parameter needs an explicit list, e.g. [false, true]")
        n = spec["n"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"{where}.n: must be a positive integer, got {n!r}")
        lo, hi = spec[lo_key], spec[hi_key]
        for key, v in ((lo_key, lo), (hi_key, hi)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{where}.{key}: must be a finite number, got {v!r}")
        if n > 1 and not hi > lo:
            raise ValueError(f"{where}.{hi_key}: must be larger than {lo_key} ({hi!r} <= {lo!r})")
        grid = np.linspace(float(lo), float(hi), n)
        vals = 10.0**grid if log else grid
        if p.kind == "int":
            if not np.all(vals == np.round(vals)):
                raise ValueError(f"{where}: the integer parameter {name} needs integer grid values (got {vals.tolist()})")
            vals = np.round(vals).astype(np.int64)
        vals = [p.check(v.item(), f"{where}") for v in vals]
        norm = {lo_key: lo, hi_key: hi, "n": n}
    else:
        raise ValueError(f"{where}: expected a list of values or a table {{log_min, log_max, n}} / {{min, max, n}}, got {spec!r}")
    arr = np.asarray(vals, dtype=p.dtype)
    if len(np.unique(arr)) != len(arr):
        raise ValueError(f"{where}: values must be distinct")
    return arr, norm


def _require_table(doc, key):
    val = doc.get(key, {})
    if not isinstance(val, dict):
        raise ValueError(f"{key}: expected a table [{key}]")
    return val


def load_config(source) -> ScanConfig:
    """Read and validate a scan config: a path to a TOML file, a TOML string or a dict.

    Unknown keys and bad values raise ``ValueError`` naming the key (``axes.r_out_au.n`` ...)."""
    if isinstance(source, ScanConfig):
        return source
    if isinstance(source, Mapping):
        doc = _deepcopy_plain(source)
    else:
        if isinstance(source, os.PathLike) or (isinstance(source, str) and "\n" not in source
                                               and not source.lstrip().startswith("[")):
            path = os.fspath(source)
            if not os.path.isfile(path):
                raise ValueError(f"config: no such file {path!r}")
            with open(path, "rb") as fh:
                raw = fh.read()
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError:
                raise ValueError(f"config: {path!r} is not UTF-8 text") from None
        elif isinstance(source, str):
            text = source
        else:
            raise ValueError(f"config: expected a path, TOML text or a dict, got {type(source).__name__}")
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"config: not valid TOML ({exc})") from None
    return _validate(doc)


def _deepcopy_plain(x):
    if isinstance(x, Mapping):
        return {str(k): _deepcopy_plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_deepcopy_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def _validate(doc: dict) -> ScanConfig:
    scan = _require_table(doc, "scan")
    for k in scan:
        if k not in _SCAN_KEYS:
            raise ValueError(f"scan.{k}: unknown key (allowed: {', '.join(_SCAN_KEYS)})")
    plugins = scan.get("plugins", [])
    if not isinstance(plugins, list) or not all(isinstance(m, str) and m for m in plugins):
        raise ValueError("scan.plugins: expected a list of module names")
    for mod in plugins:
        _import_plugin(mod)
    quantities = scan.get("quantities", _SCAN_KEYS["quantities"])
    if isinstance(quantities, str):
        quantities = [quantities]
    if not isinstance(quantities, list) or not quantities or not all(isinstance(q, str) for q in quantities):
        raise ValueError("scan.quantities: expected a non-empty list of quantity-set names")
    if len(set(quantities)) != len(quantities):
        raise ValueError("scan.quantities: names must be distinct")
    sets = [get_quantity_set(q, plugins) for q in quantities]
    chunk = scan.get("chunk_size", _SCAN_KEYS["chunk_size"])
    if isinstance(chunk, bool) or not isinstance(chunk, int) or not 1 <= chunk <= 1_000_000:
        raise ValueError(f"scan.chunk_size: must be an integer in [1, 1000000], got {chunk!r}")

    allowed_top = {"scan", "axes", "fixed", *quantities}
    for k in doc:
        if k not in allowed_top:
            known_set = k in _SETS
            hint = f" (the options of quantity set {k!r}, which is not in scan.quantities)" if known_set else ""
            raise ValueError(f"{k}: unknown key{hint} (allowed: {', '.join(sorted(allowed_top))})")

    used = []
    for s in sets:
        used += [p for p in s.parameters if p not in used]
    axes_doc = _require_table(doc, "axes")
    if not axes_doc:
        raise ValueError("axes: give at least one grid axis, e.g. mdot_msun_yr = {log_min = -8, log_max = -6, n = 16}")
    axes = []
    for name, spec in axes_doc.items():
        if name not in PARAMETERS:
            raise ValueError(f"axes.{name}: unknown parameter (known: {', '.join(PARAMETERS)})")
        if name not in used:
            raise ValueError(f"axes.{name}: no quantity set in scan.quantities reads it (they read {', '.join(used)})")
        vals, norm = _axis_values(name, spec)
        axes.append(Axis(name, vals, norm))
    fixed_doc = _require_table(doc, "fixed")
    fixed = {}
    for name, v in fixed_doc.items():
        if name not in PARAMETERS:
            raise ValueError(f"fixed.{name}: unknown parameter (known: {', '.join(PARAMETERS)})")
        if name in axes_doc:
            raise ValueError(f"fixed.{name}: also given in [axes]; give it in one place")
        fixed[name] = PARAMETERS[name].check(v, f"fixed.{name}")
    for name in used:
        if name in axes_doc or name in fixed:
            continue
        default = PARAMETERS[name].default
        if default is None:
            who = ", ".join(s.name for s in sets if name in s.parameters)
            raise ValueError(f"fixed.{name}: required by quantity set {who}; give it in [axes] or [fixed]")
        fixed[name] = default
    options = {}
    for s in sets:
        given = _require_table(doc, s.name)
        for k in given:
            if k not in s.options:
                raise ValueError(f"{s.name}.{k}: unknown option (allowed: {', '.join(s.options) or 'none'})")
        opts = dict(s.options)
        for k, v in given.items():
            opts[k] = _check_option_type(f"{s.name}.{k}", s.options[k], v)
        if s.check_options is not None:
            opts = s.check_options(opts)
        options[s.name] = opts
    # canonical document: what the file stores and what resume compares
    canon = {
        "scan": {"quantities": list(quantities), "chunk_size": chunk, "plugins": list(plugins)},
        "axes": {a.name: a.spec for a in axes},
        "fixed": {k: fixed[k] for k in sorted(fixed)},
        **{s: {k: options[s][k] for k in sorted(options[s])} for s in quantities},
    }
    return ScanConfig(tuple(quantities), chunk, tuple(plugins), tuple(axes), fixed, options, config_to_toml(canon))


def _check_option_type(where: str, default, v):
    """An option takes the TOML type of its default (an int is accepted for a float)."""
    if isinstance(default, bool) or isinstance(v, bool):
        ok = isinstance(default, bool) and isinstance(v, bool)
    elif isinstance(default, float):
        ok = isinstance(v, (int, float))
        v = float(v) if ok else v
        ok = ok and math.isfinite(v)
    else:
        ok = isinstance(v, type(default))
    if not ok:
        raise ValueError(f"{where}: expected a {type(default).__name__} like {default!r}, got {v!r}")
    return v


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"config: cannot write the non-finite number {v!r}")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise ValueError(f"config: cannot write {v!r} as TOML")


def _toml_key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() and k.isascii() else json.dumps(k)


def config_to_toml(doc: Mapping[str, Mapping[str, Any]]) -> str:
    """A two-level document (tables of key = value) as TOML text; floats written with repr, which
    round-trips exactly."""
    lines = []
    for table, body in doc.items():
        lines.append(f"[{_toml_key(table)}]")
        for k, v in body.items():
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        lines.append("")
    return "\n".join(lines)


# =============================================================================================
# Computing one chunk (runs in a worker: serial, spawned process or Dask worker)
# =============================================================================================


def _plan_payload(cfg: ScanConfig, k: int) -> dict:
    """Everything a worker needs for chunk k, as plain picklable data (no config re-parsing, so
    the point values are the main process's, bit for bit)."""
    return dict(
        chunk=k, chunk_size=cfg.chunk_size, points=cfg.chunk_points(k),
        sets=[(s.name, _SET_MODULES.get(s.name, s.compute.__module__)) for s in cfg.sets()], plugins=list(cfg.plugins),
        options={k2: dict(v) for k2, v in cfg.options.items()},
    )


def compute_chunk(payload: dict) -> dict:
    """Evaluate every quantity set on one chunk. Never raises for a point's failure: an exception
    from a set becomes STATUS_EXCEPTION at the points concerned (the set is retried point by point
    to isolate them). Returns {'chunk', 'results': {set: (values, status)}, 'errors': [(flat index,
    set, message), ...]}."""
    points = payload["points"]
    n = len(next(iter(points.values())))
    results, errors = {}, []
    for name, module in payload["sets"]:
        try:
            qset = _SETS[name] if name in _SETS else get_quantity_set(name, [module, *payload["plugins"]])
        except ValueError as exc:
            results[name] = None
            errors.append((None, name, str(exc)))
            continue
        opts = payload["options"][name]
        if qset.vmappable:
            try:
                results[name] = _call_set(qset, _pad(points, payload["chunk_size"]), opts, n)
                continue
            except Exception as exc:  # noqa: BLE001 - isolate the failing points below
                log.debug("chunk %s, set %s raised %r; retrying point by point", payload["chunk"], name, exc)
        values = {q.name: np.full(n, q.fill_value, dtype=q.dtype) for q in qset.quantities}
        status = np.full(n, STATUS_EXCEPTION, dtype=np.int32)
        for i in range(n):
            one = {k: v[i:i + 1] for k, v in points.items()}
            try:
                v1, s1 = _call_set(qset, one, opts, 1)
            except Exception as exc:  # noqa: BLE001 - recorded as a status code
                errors.append((int(points["index"][i]), name, f"{type(exc).__name__}: {exc}"))
                continue
            for q in qset.quantities:
                values[q.name][i] = v1[q.name][0]
            status[i] = s1[0]
        results[name] = (values, status)
    return {"chunk": payload["chunk"], "results": results, "errors": errors}


def _pad(points: dict, size: int) -> dict:
    n = len(next(iter(points.values())))
    if n >= size:
        return points
    return {k: np.concatenate([v, np.repeat(v[-1:], size - n)]) for k, v in points.items()}


def _call_set(qset: QuantitySet, points: dict, opts: dict, n: int):
    """Call a set, check its output against the declaration, trim padding, apply fills."""
    sub = {p: points[p] for p in qset.parameters}
    if qset.needs_index:
        sub["index"] = points["index"]
    values, status = qset.compute(sub, dict(opts))
    missing = [q.name for q in qset.quantities if q.name not in values]
    if missing:
        raise RuntimeError(f"quantity set {qset.name!r} did not return {', '.join(missing)}")
    status = np.asarray(status).astype(np.int32).reshape(-1)[:n]
    out = {}
    for q in qset.quantities:
        v = np.asarray(values[q.name]).reshape(-1)[:n].astype(q.dtype)
        if v.shape != (n,) or status.shape != (n,):
            raise RuntimeError(f"quantity set {qset.name!r}: {q.name} has shape {v.shape}, expected ({n},)")
        out[q.name] = np.where(status < 0, q.fill_value, v).astype(q.dtype)
    return out, status


# =============================================================================================
# HDF5 file
# =============================================================================================


def _flat_slabs(shape: tuple[int, ...], a: int, b: int):
    """Cover the C-order flat index range [a, b) of an array of ``shape`` by hyperslabs; yields
    (selection tuple, offset of the slab's first element from a, slab shape)."""
    if a >= b:
        return
    if len(shape) == 1:
        yield (slice(a, b),), 0, (b - a,)
        return
    inner = int(np.prod(shape[1:], dtype=np.int64))
    i0, r0 = divmod(a, inner)
    i1, r1 = divmod(b, inner)
    if i0 == i1:
        for sel, off, shp in _flat_slabs(shape[1:], r0, r1):
            yield (i0,) + sel, off, shp
        return
    start = a
    if r0:
        for sel, off, shp in _flat_slabs(shape[1:], r0, inner):
            yield (i0,) + sel, off, shp
        i0 += 1
        start = i0 * inner
    if i1 > i0:
        yield (slice(i0, i1),) + tuple(slice(None) for _ in shape[1:]), start - a, (i1 - i0,) + tuple(shape[1:])
    if r1:
        for sel, off, shp in _flat_slabs(shape[1:], 0, r1):
            yield (i1,) + sel, i1 * inner - a + off, shp


def _write_flat(ds, shape, a, values):
    b = a + len(values)
    for sel, off, shp in _flat_slabs(shape, a, b):
        n = int(np.prod(shp, dtype=np.int64))
        ds[sel] = values[off:off + n].reshape(shp)


def _str_array(items):
    import h5py

    return np.array(list(items), dtype=h5py.string_dtype())


def _create_file(path: str, cfg: ScanConfig) -> None:
    """Create the scan file with every dataset allocated and filled (NaN / -1 / False), then
    move it into place, so a half-created file is never mistaken for a scan."""
    import h5py

    from . import __version__

    tmp = path + ".part"
    try:
        _fill_file(tmp, cfg, h5py, __version__)
    except BaseException:  # a failed or interrupted creation leaves no .part behind
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    os.replace(tmp, path)


def _fill_file(tmp, cfg, h5py, __version__):
    shape = cfg.shape
    dims = _str_array(a.name for a in cfg.axes)
    with h5py.File(tmp, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["sgdisc_version"] = __version__
        f.attrs["config_toml"] = cfg.toml
        f.attrs["axes"] = dims
        f.attrs["shape"] = np.asarray(shape, dtype=np.int64)
        f.attrs["quantity_sets"] = _str_array(cfg.quantities)
        f.attrs["chunk_size"] = cfg.chunk_size
        f.attrs["n_chunks"] = cfg.n_chunks
        f.attrs["order"] = "C order over the axes, in the order of the 'axes' attribute; chunk k = flat points [k*chunk_size, (k+1)*chunk_size)"
        g = f.create_group("axes")
        for ax in cfg.axes:
            d = g.create_dataset(ax.name, data=ax.values, track_times=False)
            d.attrs["unit"] = ax.param.unit
            d.attrs["description"] = ax.param.description
            d.attrs["spec"] = _toml_value(ax.spec)
        fixed = f.create_group("fixed")
        for k in sorted(cfg.fixed):
            fixed.attrs[k] = np.asarray(cfg.fixed[k], dtype=PARAMETERS[k].dtype)
            fixed.attrs[k + ".unit"] = PARAMETERS[k].unit
        d = f.create_dataset("done", data=np.zeros(shape, dtype=bool), track_times=False)
        d.attrs["dims"] = dims
        d.attrs["description"] = "True where the point has been computed (its values are final)"
        for s in cfg.sets():
            g = f.create_group(s.name)
            g.attrs["description"] = s.description
            g.attrs["vmappable"] = bool(s.vmappable)
            g.attrs["options_toml"] = config_to_toml({s.name: cfg.options[s.name]})
            for q in s.quantities:
                d = g.create_dataset(q.name, data=np.full(shape, q.fill_value, dtype=q.dtype), track_times=False)
                d.attrs["unit"] = q.unit
                d.attrs["description"] = q.description
                d.attrs["dims"] = dims
            d = g.create_dataset("status", data=np.full(shape, STATUS_NOT_COMPUTED, dtype=np.int32), track_times=False)
            d.attrs["dims"] = dims
            d.attrs["codes"] = json.dumps({str(c): n for c, n in sorted(s.all_status_codes.items())})
            d.attrs["description"] = "per-point status: 0 ok, > 0 the set's own codes, < 0 common codes (see 'codes')"


def _open_for_resume(path: str, cfg: ScanConfig) -> np.ndarray:
    """Check that ``path`` is a scan of this very config; returns its flat ``done`` mask."""
    import h5py

    from . import __version__

    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"resume: cannot open {path!r} as HDF5 ({exc})") from None
    with f:
        if f.attrs.get("format") != FORMAT:
            raise ValueError(f"resume: {path!r} is not an sgdisc scan file")
        if f.attrs.get("config_toml") != cfg.toml:
            raise ValueError(f"resume: the config differs from the one stored in {path!r} "
                             "(read it with sgdisc.scan.read_scan(path).config_toml)")
        if f.attrs.get("sgdisc_version") != __version__:
            raise ValueError(f"resume: {path!r} was written by sgdisc {f.attrs.get('sgdisc_version')}, "
                             f"this is {__version__}; results would mix versions")
        return np.asarray(f["done"][...]).reshape(-1)


def _open_rw(path: str, patience_s: float = 60.0):
    """Open for writing, waiting up to ``patience_s`` while another process holds a lock on the
    file (an h5py reader opened without ``locking=False``)."""
    import h5py

    t_end = time.monotonic() + patience_s
    delay = 0.05
    while True:
        try:
            return h5py.File(path, "r+")
        except OSError:
            if time.monotonic() > t_end:
                raise
            time.sleep(delay)
            delay = min(2 * delay, 2.0)


def _write_chunk(path: str, cfg: ScanConfig, out: dict) -> None:
    """Write one chunk's results, then its ``done`` flags; the file is closed afterwards."""
    k = out["chunk"]
    a = k * cfg.chunk_size
    n = min(cfg.chunk_size, cfg.n_points - a)
    shape = cfg.shape
    with _open_rw(path) as f:
        for s in cfg.sets():
            res = out["results"].get(s.name)
            if res is None:  # the set could not be loaded on the worker
                values = {q.name: np.full(n, q.fill_value, dtype=q.dtype) for q in s.quantities}
                status = np.full(n, STATUS_EXCEPTION, dtype=np.int32)
            else:
                values, status = res
            for q in s.quantities:
                _write_flat(f[s.name][q.name], shape, a, np.asarray(values[q.name], dtype=q.dtype))
            _write_flat(f[s.name]["status"], shape, a, np.asarray(status, dtype=np.int32))
        f.flush()
        _write_flat(f["done"], shape, a, np.ones(n, dtype=bool))


# =============================================================================================
# Backends and the driver
# =============================================================================================


@dataclasses.dataclass
class ScanReport:
    """What a run did: points in the grid, computed by this run, still missing (infrastructure
    failures: rerun with resume=True), status counts per set over the whole file, the first
    ``max_errors`` per-point errors of this run as (flat index, set, message) and how many there
    were, wall time [s]."""

    path: str
    n_points: int
    n_computed: int
    n_missing: int
    status_counts: dict
    errors: list
    n_errors: int
    wall_s: float
    backend: str


class _Progress:
    """tqdm progress bar (points, rate, ETA) or nothing."""

    def __init__(self, total, initial, enabled):
        self.bar = None
        if enabled:
            try:
                from tqdm.auto import tqdm
            except ImportError:  # pragma: no cover - tqdm is a dependency; degrade to no bar
                tqdm = None
            if tqdm is not None:
                self.bar = tqdm(total=total, initial=initial, unit="pt", desc="scan", dynamic_ncols=True,
                                smoothing=0.1, file=sys.stderr)

    def update(self, n):
        if self.bar is not None:
            self.bar.update(n)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _worker_init(driver_pid=None):  # pragma: no cover - runs in spawned processes
    import sgdisc  # noqa: F401  (x64 on before any computation)

    if driver_pid is not None:
        _watch_driver(driver_pid)


WATCH_INTERVAL_S = 0.5


def _watch_driver(driver_pid: int) -> None:  # pragma: no cover - runs in spawned processes
    """Exit this worker within WATCH_INTERVAL_S once the driver is gone (killed, even with SIGKILL,
    which leaves no chance to shut the pool down): a daemon thread polls the parent pid; an
    orphan is re-parented, so getppid() changes."""
    import threading

    def watch():
        while True:
            time.sleep(WATCH_INTERVAL_S)
            if os.getppid() != driver_pid:
                os._exit(3)

    threading.Thread(target=watch, name="sgdisc-driver-watch", daemon=True).start()


def _check_grid_size(cfg, parent) -> None:
    """Refuse a grid whose file would not fit (memory while it is created, disk) before any work."""
    import shutil

    from .plan import format_bytes, plan_scan_grid

    n_q = sum(len(s.quantities) + 1 for s in cfg.sets())
    plan_scan_grid(cfg.n_points, len(cfg.axes), n_q, cfg.chunk_size)
    need = cfg.n_points * (1 + sum(4 + sum(np.dtype(q.dtype).itemsize for q in s.quantities) for s in cfg.sets()))
    try:
        free = shutil.disk_usage(parent).free
    except OSError:  # pragma: no cover
        return
    if need > free:
        raise ValueError(f"out: the scan file of {cfg.n_points:.3g} points needs ~{format_bytes(need)}, "
                         f"{format_bytes(free)} free in {parent!r}")


def run_scan(config, out, *, resume: bool = False, overwrite: bool = False, backend: str = "serial",
             workers: int | None = None, dask_address: str | None = None, dask_client=None,
             dask_processes: bool = True, progress: bool = True, max_errors: int = 100) -> ScanReport:
    """Run (or resume) a scan and write it to the HDF5 file ``out``.

    config: path to a TOML file, TOML text, dict or ScanConfig. resume: keep the points already in
    ``out`` (its stored config must equal this one) and compute only the missing ones; a missing
    file is simply started. backend: 'serial' (this process), 'local' (``workers`` spawned
    processes, default os.cpu_count()) or 'dask' (``dask_client``, or a scheduler at
    ``dask_address`` such as 'tcp://host:8786', or else a LocalCluster of ``workers`` workers,
    processes unless ``dask_processes=False``). progress: a tqdm bar on stderr.
    """
    t0 = time.perf_counter()
    cfg = load_config(config)
    if backend not in BACKENDS:
        raise ValueError(f"backend: must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers: must be a positive integer, got {workers!r}")
    if (dask_address or dask_client is not None) and backend != "dask":
        raise ValueError("dask_address: only used with backend='dask'")
    if dask_address is not None and not (isinstance(dask_address, str) and "://" in dask_address):
        raise ValueError(f"dask_address: expected a scheduler address like 'tcp://host:8786', got {dask_address!r}")
    path = os.fspath(out)
    if not path:
        raise ValueError("out: empty path")
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise ValueError(f"out: directory {parent!r} does not exist")
    if os.path.isdir(path):
        raise ValueError(f"out: {path!r} is a directory; give the HDF5 file to write")
    if not os.access(parent, os.W_OK):
        raise ValueError(f"out: cannot write in {parent!r} (permission denied)")
    _check_grid_size(cfg, parent)
    created = False
    if os.path.exists(path) and resume:
        done = _open_for_resume(path, cfg)
    else:
        if os.path.exists(path) and not overwrite:
            raise ValueError(f"out: {path!r} exists; resume it (--resume) or overwrite it (--overwrite)")
        _create_file(path, cfg)
        created = True
        done = np.zeros(cfg.n_points, dtype=bool)
    todo = [k for k in range(cfg.n_chunks) if not done[k * cfg.chunk_size:(k + 1) * cfg.chunk_size].all()]
    bar = _Progress(cfg.n_points, int(done.sum()), progress)
    state = {"computed": 0, "errors": [], "n_errors": 0, "failed_chunks": []}

    def handle(result):
        _write_chunk(path, cfg, result)
        k = result["chunk"]
        n = min(cfg.chunk_size, cfg.n_points - k * cfg.chunk_size)
        state["computed"] += n
        for e in result["errors"]:
            log.info("scan point %s, set %s: %s", *e)
            state["n_errors"] += 1
            if len(state["errors"]) < max_errors:
                state["errors"].append(e)
        bar.update(n)

    def failed(k, exc):
        state["failed_chunks"].append(k)
        if len(state["failed_chunks"]) <= 3:
            log.error("scan chunk %d failed (%s: %s); its points stay missing, rerun with resume", k,
                      type(exc).__name__, exc)
        elif len(state["failed_chunks"]) == 4:
            log.error("further chunk failures are not shown; the report counts the missing points")

    try:
        if todo:
            if backend == "serial":
                for k in todo:
                    handle(compute_chunk(_plan_payload(cfg, k)))
            elif backend == "local":
                _run_local(cfg, todo, workers or os.cpu_count() or 1, handle, failed)
            else:
                _run_dask(cfg, todo, workers, dask_address, dask_client, dask_processes, handle, failed)
    except BaseException:
        if created and state["computed"] == 0 and os.path.exists(path):
            os.remove(path)  # a new scan that computed nothing (no scheduler, Ctrl-C at once) leaves no file
        raise
    finally:
        bar.close()
    counts = _status_counts(path, cfg)
    n_missing = cfg.n_points - int(_read_done(path).sum())
    return ScanReport(path, cfg.n_points, state["computed"], n_missing, counts, state["errors"], state["n_errors"],
                      time.perf_counter() - t0, backend)


def _run_local(cfg, todo, n_workers, handle, failed):
    ctx = multiprocessing.get_context("spawn")  # JAX is multithreaded: never fork it
    window = 2 * n_workers
    def new_pool():
        return _cf.ProcessPoolExecutor(max_workers=n_workers, mp_context=ctx, initializer=_worker_init,
                                       initargs=(os.getpid(),))

    ex = new_pool()
    tries = {}  # chunk -> pool breaks while it ran alone
    isolate = set()  # chunks caught in a pool break: they run one at a time until they pass
    queue = list(todo)
    try:
        pending = {}
        while queue or pending:
            while queue and len(pending) < window:
                if pending and (queue[0] in isolate or any(k in isolate for k in pending.values())):
                    break
                k = queue.pop(0)
                try:
                    pending[ex.submit(compute_chunk, _plan_payload(cfg, k))] = k
                except BrokenProcessPool:
                    queue.insert(0, k)
                    break
            if not pending:  # the pool broke before anything could be queued: a fresh one
                ex.shutdown(wait=False, cancel_futures=True)
                ex = new_pool()
                continue
            alone = len(pending) == 1
            finished, _ = _cf.wait(pending, return_when=_cf.FIRST_COMPLETED)
            broken = False
            for fut in finished:
                k = pending.pop(fut)
                try:
                    res = fut.result()
                except BrokenProcessPool as exc:  # a worker died (killed, out of memory)
                    broken = True
                    if alone:  # it died with this chunk alone: the chunk's fault
                        tries[k] = tries.get(k, 0) + 1
                        if tries[k] > MAX_CHUNK_RETRIES:  # recorded (points stay missing), not fatal
                            failed(k, exc)
                            isolate.discard(k)
                            continue
                    isolate.add(k)
                    queue.insert(0, k)
                    continue
                except Exception as exc:  # noqa: BLE001 - the chunk itself failed: leave it missing
                    failed(k, exc)
                    continue
                isolate.discard(k)
                handle(res)
            if broken:  # the other chunks of the dead pool are retried, one at a time, in a fresh one
                for fut, k in list(pending.items()):
                    isolate.add(k)
                    queue.insert(0, k)
                pending.clear()
                ex.shutdown(wait=False, cancel_futures=True)
                ex = new_pool()
    except BaseException:
        ex.shutdown(wait=False, cancel_futures=True)  # Ctrl-C: do not wait for queued chunks
        raise
    ex.shutdown(wait=True)


MAX_CHUNK_RETRIES = 2  # a chunk whose worker died is retried this many times in a fresh pool


DASK_CONNECT_TIMEOUT_S = 10.0


def _run_dask(cfg, todo, n_workers, address, client, processes, handle, failed):
    try:
        import distributed
    except ImportError:
        raise ValueError("backend: 'dask' needs the 'distributed' package (pip install distributed)") from None
    own_cluster = own_client = None
    try:
        if client is None:
            if address is not None:
                try:
                    own_client = client = distributed.Client(address, timeout=DASK_CONNECT_TIMEOUT_S)
                except (OSError, TimeoutError) as exc:
                    raise ValueError(f"--dask: cannot reach the Dask scheduler at {address} within "
                                     f"{DASK_CONNECT_TIMEOUT_S:g} s ({type(exc).__name__})") from None
            else:
                own_cluster = distributed.LocalCluster(n_workers=n_workers or 1, threads_per_worker=1,
                                                       processes=processes, dashboard_address=None)
                own_client = client = distributed.Client(own_cluster)
        def window():  # re-read: an adaptive (dask-jobqueue) cluster gains workers while we run
            return max(4, 2 * sum(client.nthreads().values()))

        keys = {}
        ac = distributed.as_completed()
        it = iter(todo)

        def submit(k):
            fut = client.submit(compute_chunk, _plan_payload(cfg, k), pure=False)
            keys[fut.key] = k
            ac.add(fut)

        for _, k in zip(range(window()), it):
            submit(k)
        for fut in ac:
            k = keys.pop(fut.key)
            try:
                res = fut.result()
            except Exception as exc:  # noqa: BLE001 - lost/killed worker: leave the chunk missing
                failed(k, exc)
            else:
                handle(res)
            fut.release()
            for _, k in zip(range(max(1, window() - ac.count())), it):
                submit(k)
    finally:
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()


def _read_done(path):
    import h5py

    with h5py.File(path, "r") as f:
        return np.asarray(f["done"][...]).reshape(-1)


def _status_counts(path, cfg):
    import h5py

    out = {}
    with h5py.File(path, "r") as f:
        for s in cfg.sets():
            st = np.asarray(f[s.name]["status"][...])
            codes = s.all_status_codes
            vals, counts = np.unique(st, return_counts=True)
            out[s.name] = {codes.get(int(v), str(int(v))): int(c) for v, c in zip(vals, counts)}
    return out


# =============================================================================================
# Reading back
# =============================================================================================


@dataclasses.dataclass
class ScanData:
    """A scan file in memory: axes (name -> values), units (axis or quantity -> unit), data
    (set -> quantity -> array over the axes, 'status' included), done mask, canonical config text."""

    axes: dict
    units: dict
    data: dict
    done: np.ndarray
    config_toml: str

    @property
    def config(self) -> dict:
        return tomllib.loads(self.config_toml)

    def __getitem__(self, key: str) -> np.ndarray:
        """``scan['disc/q']`` or, when the name is unique, ``scan['q']``."""
        if "/" in key:
            s, q = key.split("/", 1)
            return self.data[s][q]
        hits = [d[key] for d in self.data.values() if key in d]
        if len(hits) != 1:
            raise KeyError(f"{key!r}: {'not found' if not hits else 'ambiguous; use set/quantity'}")
        return hits[0]


def read_scan(path) -> ScanData:
    """Load a scan file written by :func:`run_scan` (also while a scan is writing it: the file is
    opened without HDF5 file locking, and points whose ``done`` is False are not final)."""
    import h5py

    with h5py.File(os.fspath(path), "r", locking=False) as f:
        if f.attrs.get("format") != FORMAT:
            raise ValueError(f"path: {os.fspath(path)!r} is not an sgdisc scan file")
        names = [n.decode() if isinstance(n, bytes) else str(n) for n in f.attrs["axes"]]
        axes = {n: np.asarray(f["axes"][n][...]) for n in names}
        units = {n: str(f["axes"][n].attrs["unit"]) for n in names}
        data = {}
        for s in f.attrs["quantity_sets"]:
            s = s.decode() if isinstance(s, bytes) else str(s)
            data[s] = {}
            for q, ds in f[s].items():
                data[s][q] = np.asarray(ds[...])
                if "unit" in ds.attrs:
                    units[f"{s}/{q}"] = str(ds.attrs["unit"])
        return ScanData(axes, units, data, np.asarray(f["done"][...]), str(f.attrs["config_toml"]))
