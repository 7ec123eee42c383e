"""The scene configuration of ``sgdisc run``: one schema, declared once (docs/detect.md, "Configuration").

``SCHEMA`` is a table of frozen ``Key`` entries -- section, name, default, kind, bounds, unit and
meaning of every key. Everything else comes from it:

- ``DEFAULT_CONFIG`` (the nested dict of defaults, Hall et al. 2016 Fig. 6.8a),
- ``validate_config`` and its one-line ``ValueError`` messages (``section.key: must be ...``),
- ``RANGES``, the physical ranges of issue 14 (the keys whose ``Key.physical`` is set),
- ``examples/default_scene.toml`` (``scene_toml``) and the key table of docs/detect.md
  (``docs_table``); tests/test_config_schema.py checks that both agree with the schema, and
  ``python -m sgdisc.config --write`` regenerates them.

Cross-key and scene checks (r_out > r_in, frequencies in an ALMA band and apart, PWV list length,
the array / weighting / declination / atmosphere as the observe stage sees them) follow the per-key
checks. ``pwv_for`` and ``scene_for`` turn a validated config into the observe stage's ``Scene``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import pathlib
import tomllib

__all__ = ["Key", "SCHEMA", "DEFAULT_CONFIG", "TOP_LEVEL", "FIDELITIES", "TEMPERATURES", "RANGES",
           "default_config", "validate_config", "load_config", "read_toml", "pwv_for", "scene_for",
           "PAPER_PWV_MM", "DEFAULT_PWV_MM", "MIN_FREQ_SEPARATION_GHZ", "scene_toml", "docs_table"]

# Hall et al. 2016 ch. 7: PWV per band centre [mm] (sgdisc.observe.PAPER_BANDS); "paper" applies a band's
# value to every frequency in that ALMA band (pwv_for)
PAPER_PWV_MM = {220.0: 2.784, 345.0: 1.262, 460.0: 1.262, 680.0: 0.472}
DEFAULT_PWV_MM = 1.262  # for bands the paper did not use
MIN_FREQ_SEPARATION_GHZ = 1.0  # two scene frequencies closer than this are one observation (continuum 7.5 GHz wide)
FIDELITIES = ("auto", "max")
TEMPERATURES = ("semi-analytic", "mcrt-2d", "mcrt-3d")


# ------------------------------------------------------------------------------ the checks
def _num(where, v, *, positive=False, nonneg=False, lo=None, hi=None, integer=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{where}: must be a number, got {v!r}")
    if integer and (not isinstance(v, int) and not float(v).is_integer()):
        raise ValueError(f"{where}: must be an integer, got {v!r}")
    v = int(v) if integer else float(v)
    if not math.isfinite(v):
        raise ValueError(f"{where}: must be finite, got {v!r}")
    if positive and not v > 0:
        raise ValueError(f"{where}: must be positive, got {v!r}")
    if nonneg and v < 0:
        raise ValueError(f"{where}: must be >= 0, got {v!r}")
    if lo is not None and v < lo:
        raise ValueError(f"{where}: must be >= {lo}, got {v!r}")
    if hi is not None and v > hi:
        raise ValueError(f"{where}: must be <= {hi}, got {v!r}")
    return v


def _choice(where, v, options):
    if not isinstance(v, str) or v not in options:
        raise ValueError(f"{where}: must be one of {list(options)}, got {v!r}")
    return v


def _bool(where, v):
    if not isinstance(v, bool):
        raise ValueError(f"{where}: must be true or false, got {v!r}")
    return v


def _str(where, v):
    if not isinstance(v, str) or not v:
        raise ValueError(f"{where}: must be a non-empty string, got {v!r}")
    return v


# ------------------------------------------------------------------------------ the schema
@dataclasses.dataclass(frozen=True)
class Key:
    """One configuration key.

    kind: "number" (float), "integer", "choice" (one of ``choices``), "bool" or "string";
    lo, hi: inclusive bounds, positive / nonneg: > 0 / >= 0; ``physical``: lo, hi are the key's
    physical range (``RANGES``, issue 14). ``words``: strings accepted besides a number ("auto",
    "paper"; for "choice" keys with bounds, the named tables besides a number, e.g. trx).
    ``listed``: a list of such numbers is accepted ("list": a scalar becomes a one-element list and
    an empty list is refused with ``empty``; "or-list": a list stays a list, a scalar a scalar).
    unit and doc: for the example config and the docs table (``doc`` may run over several lines)."""

    section: str | None  # None: top level
    name: str
    default: object
    kind: str = "number"
    unit: str = ""
    doc: str = ""
    lo: float | None = None
    hi: float | None = None
    positive: bool = False
    nonneg: bool = False
    physical: bool = False
    choices: tuple = ()
    words: tuple = ()
    listed: str = ""  # "", "list" or "or-list"
    empty: str = ""

    @property
    def where(self) -> str:
        return self.name if self.section is None else f"{self.section}.{self.name}"

    def _number(self, where, v):
        return _num(where, v, positive=self.positive, nonneg=self.nonneg, lo=self.lo, hi=self.hi,
                    integer=self.kind == "integer")

    def check(self, v):
        """The validated value (``ValueError`` naming ``section.key``)."""
        w = self.where
        if self.kind == "bool":
            return _bool(w, v)
        if self.kind == "string":
            return _str(w, v)
        if self.kind == "choice" and not (self.lo is not None and not isinstance(v, str)):
            return _choice(w, v, self.choices)  # trx: a table name, or a number within bounds
        if isinstance(v, str) and v in self.words:
            return v
        if self.listed == "list":
            vals = v if isinstance(v, list) else [v]
            if not vals:
                raise ValueError(f"{w}: {self.empty}")
            return [self._number(f"{w}[{i}]", x) for i, x in enumerate(vals)]
        if self.listed == "or-list" and isinstance(v, list):
            return [self._number(f"{w}[{i}]", x) for i, x in enumerate(v)]
        return self._number(w, v)


def _k(section, name, default, doc, unit="", **kw):
    return Key(section, name, default, unit=unit, doc=doc, **kw)


_PHYS = dict(physical=True)
SCHEMA: tuple[Key, ...] = (
    _k(None, "fidelity", "auto", "\"auto\": model what the scene needs (choices and reasons in summary.json);\n"
       "\"max\": the full chain (mcrt-3d temperatures, interferometer mode, all dust sizes)",
       kind="choice", choices=FIDELITIES),
    _k(None, "seed", 0, "noise seed (JAX PRNG key); the same seed gives the same noisy images", kind="integer",
       nonneg=True, hi=2**32 - 1),
    # Physical ranges [lo, hi] (issue 14: every key bounded; the plan (sgdisc.plan) bounds the cost of what
    # remains). Protostars: brown-dwarf to B-star masses, radii and T_eff; accretion rates from a quiescent
    # T Tauri disc to above an FU Ori outburst; irradiation below dust sublimation (~1500 K).
    _k("star", "mass_msun", 1.0, "stellar mass", "Msun", lo=0.05, hi=20.0, **_PHYS),
    _k("star", "radius_rsun", 2.325, "stellar radius (Hall et al. 2016)", "Rsun", lo=0.1, hi=100.0, **_PHYS),
    _k("star", "teff_k", 4350.0, "effective temperature", "K", lo=1000.0, hi=50000.0, **_PHYS),
    _k("disc", "mdot_msun_yr", 2.8e-7, "accretion rate", "Msun/yr", lo=1e-12, hi=1e-2, **_PHYS),
    _k("disc", "r_out_au", 100.0, "outer radius (> r_in_au)", "au", lo=0.1, hi=1e4, **_PHYS),
    _k("disc", "r_in_au", 1.0, "inner radius", "au", lo=0.01, hi=1e3, **_PHYS),
    _k("disc", "t_irr_k", 0.0, "irradiation temperature floor", "K", lo=0.0, hi=1500.0, **_PHYS),
    _k("disc", "preset", "physical", "\"physical\" (dimensionally correct cooling) or \"hall2016\" (the published "
       "method)", kind="choice", choices=("physical", "hall2016")),
    _k("disc", "alpha_visc", 0.01, "non-gravitational viscosity alpha", lo=0.0, hi=1.0, **_PHYS),
    _k("spiral", "m", 10, "number of arms (integer), or \"auto\" (m = round(1/q), Dong et al. 2015)",
       kind="integer", lo=1, hi=100, words=("auto",), **_PHYS),
    _k("spiral", "a_au", 13.5, "spiral scale radius a: theta_sp = ln(R/a)/b (Hall et al. 2016 Eq. 9)", "au",
       lo=1e-3, hi=1e4, **_PHYS),
    _k("spiral", "b", 0.38, "spiral pitch parameter b", lo=1e-3, hi=10.0, **_PHYS),
    _k("spiral", "amplitude", "alpha", "\"alpha\" (A = alpha_grav^1/2), \"beta\" (A = beta^-1/2) or \"fixed_beta\"",
       kind="choice", choices=("alpha", "beta", "fixed_beta")),
    _k("dust", "a_max_um", 2000.0, "largest grain (MRN q = 3.5 from 0.1 um)", "um", lo=0.1, hi=1e5, **_PHYS),
    _k("dust", "n_sizes", 20, "size bins (fidelity \"auto\" uses 1 when that gives the same image: well-mixed\n"
       "dust at one temperature)", kind="integer", lo=1, hi=200),
    _k("dust", "trapping", False, "true: Stokes-number dust trapping in the arms (Hall 2018 ch. 7)", kind="bool"),
    _k("rt", "temperature", "semi-analytic", "\"semi-analytic\", \"mcrt-2d\" or \"mcrt-3d\"", kind="choice",
       choices=TEMPERATURES),
    _k("rt", "n_photons", 100000, "Monte Carlo packets (mcrt models only)", kind="integer", lo=1000, hi=10**10,
       **_PHYS),
    _k("scene", "freq_ghz", [220.0, 680.0], "observing frequencies (one image and observation each), each inside "
       "an\nALMA band (B3 84-116 ... B10 787-950) and >= 1 GHz from the others", "GHz", lo=35.0, hi=950.0,
       listed="list", empty="must list at least one frequency"),
    # 1 pc: the nearest stars; 1e5 pc: beyond the Local Group a disc is a point at any ALMA beam
    _k("scene", "distance_pc", 140.0, "distance", "pc", lo=1.0, hi=1e5, **_PHYS),
    _k("scene", "inclination_deg", 0.0, "inclination, 0 = face-on", "deg", lo=0.0, hi=89.0),
    _k("scene", "pa_deg", 0.0, "position angle of the major axis (east of north)", "deg", lo=-360.0, hi=360.0,
       **_PHYS),
    _k("scene", "array", "C40-8", "ALMA configuration (C40-1 ... C40-9, C43-1 ... C43-10, alma.cycleN.M)",
       kind="string"),
    # 10 s: one integration; one day: the source sets below 20 deg elevation long before
    _k("scene", "time_s", 3600.0, "on-source time", "s", lo=10.0, hi=86400.0, **_PHYS),
    _k("scene", "pwv_mm", "paper", "PWV: a number, a list (one per frequency) or \"paper\" (Hall et al. 2016\n"
       "ch. 7 per ALMA band: 2.784 mm in band 6 (220 GHz), 1.262 in bands 7/8\n"
       "(345/460), 0.472 in band 9 (680); 1.262 in the other bands)", "mm", positive=True, words=("paper",),
       listed="or-list"),
    _k("scene", "dec_deg", -24.0, "source declination", "deg", lo=-90.0, hi=90.0),
    _k("scene", "weighting", "briggs:0.5", "imaging weights: \"natural\", \"uniform\" or \"briggs:R\"",
       kind="string"),
    _k("scene", "mode", "auto", "observation: \"beam\" (fast), \"uv\" (interferometer + CLEAN) or \"auto\"\n"
       "(beam mode only if the array recovers >= 90 % of the flux)", kind="choice", choices=("auto", "beam", "uv")),
    _k("scene", "allow_any_frequency", False, "true: frequencies between the bands too, with trx a receiver "
       "temperature in K", kind="bool"),
    _k("scene", "trx", "casa6.7", "receiver temperatures: \"casa6.7\", \"casa4\" (thesis era) or a number [K]",
       kind="choice", choices=("casa6.7", "casa4"), lo=1.0, hi=1e5, **_PHYS),
    # CLEAN threshold in units of the thermal RMS (sgdisc.observe.Scene)
    _k("scene", "clean_threshold_rms", 3.0, "uv mode: CLEAN (major/minor cycles, as tclean) to this many x the "
       "thermal RMS\nin the mask (>= 1); summary.json records iterations and stop_reason", lo=1.0),
    _k("scene", "clean_niter", 100000, "iteration guard over all cycles (stop_reason \"max_iterations\" when hit)",
       kind="integer", lo=1),
    _k("scene", "clean_mask_arcsec", "auto", "clean mask radius; \"auto\": 1.2 x the 99 %-flux radius + one beam",
       "arcsec", positive=True, words=("auto",)),
    _k("scene", "deconvolver", "hogbom", "\"hogbom\" or \"multiscale\" (Cornwell 2008; better on extended discs, "
       "~4x slower)", kind="choice", choices=("hogbom", "multiscale")),
    _k("scene", "scales", [0.0, 1.0, 3.0], "multiscale scale sizes (0 = point components)", "beam FWHMs",
       nonneg=True, listed="list", empty="must list at least one scale (beam FWHMs, 0 = point)"),
    _k("scene", "cyclefactor", 1.0, "tclean's: minor cycles stop at cyclefactor x PSF sidelobe x peak residual",
       positive=True),
    _k("detect", "blind", True, "the blind spiral search (sgdisc.blind; docs/detect.md, \"Blind detection\")",
       kind="bool"),
    _k("detect", "n_null", 200, "spiral-free noise realisations for its null distribution (false-alarm "
       "probability)", kind="integer", lo=20, hi=100000),
    _k("detect", "n_real", 100, "noise realisations of the real disc for p_detected (they reuse the null's noise "
       "draws)", kind="integer", lo=0, hi=100000),
    _k("output", "dir", "sgdisc_run", "output directory (the --out option overrides it)", kind="string"),
)
TOP_LEVEL = tuple(k.name for k in SCHEMA if k.section is None)
SECTIONS = tuple(dict.fromkeys(k.section for k in SCHEMA if k.section is not None))
_BY_NAME = {(k.section, k.name): k for k in SCHEMA}


def _defaults() -> dict:
    cfg = {}
    for k in SCHEMA:
        (cfg if k.section is None else cfg.setdefault(k.section, {}))[k.name] = copy.deepcopy(k.default)
    return cfg


DEFAULT_CONFIG = _defaults()
# issue 14's physical ranges [lo, hi] of the numeric keys (the property test draws inside them)
RANGES = {(k.section, k.name): (k.lo, k.hi) for k in SCHEMA if k.physical}


def default_config() -> dict:
    """A deep copy of the built-in default scene (Hall et al. 2016 Fig. 6.8a)."""
    return copy.deepcopy(DEFAULT_CONFIG)


# ------------------------------------------------------------------------------ validation
def _keyname(k) -> str:
    """A key as a message shows it: plain if it is a name, else quoted (one line, whatever it holds)."""
    return k if isinstance(k, str) and k.replace("-", "_").isidentifier() and k.isascii() else repr(k)


def validate_config(doc: dict) -> dict:
    """Defaults filled in, every key and value checked (``ValueError`` naming ``section.key``)."""
    if not isinstance(doc, dict):
        raise ValueError("config: must be a table")
    cfg = default_config()
    for k, v in doc.items():
        if k in TOP_LEVEL:
            cfg[k] = _BY_NAME[(None, k)].check(v)
            continue
        if k not in DEFAULT_CONFIG:
            raise ValueError(f"{_keyname(k)}: unknown key (allowed: {', '.join(TOP_LEVEL + SECTIONS)})")
        if not isinstance(v, dict):
            raise ValueError(f"{k}: must be a table [{k}]")
        for kk, vv in v.items():
            if kk not in DEFAULT_CONFIG[k]:
                raise ValueError(f"{k}.{_keyname(kk)}: unknown key (allowed in [{k}]: {', '.join(DEFAULT_CONFIG[k])})")
            cfg[k][kk] = _BY_NAME[(k, kk)].check(vv)
    d = cfg["disc"]
    if d["r_out_au"] <= d["r_in_au"]:
        raise ValueError(f"disc.r_out_au: must exceed disc.r_in_au ({d['r_in_au']:g}), got {d['r_out_au']:g}")
    _check_frequencies(cfg["scene"])
    pw = cfg["scene"]["pwv_mm"]
    if isinstance(pw, list) and len(pw) != len(cfg["scene"]["freq_ghz"]):
        raise ValueError(f"scene.pwv_mm: {len(pw)} values for {len(cfg['scene']['freq_ghz'])} frequencies")
    # scene-level checks by the observe stage (array name, weighting, band range)
    for f in cfg["scene"]["freq_ghz"]:
        try:
            sc = scene_for(cfg, f)
            _check_sky(sc)
        except ValueError as exc:
            msg = str(exc)
            found = [(msg.find(k), k) for k in ("array", "weighting", "dec_deg", "time_s", "pwv_mm", "freq_ghz", "trx")
                     if k in msg]
            key = min(found)[1] if found else "freq_ghz"  # the key the message names first
            raise ValueError(f"scene.{key}: {msg}") from None
    return cfg


def _check_sky(sc) -> None:
    """T_sys at the source's transit elevation: refuses an opaque atmosphere (noise.TAU_MAX) before any work."""
    from .observe import noise
    from .observe.arrays import ALMA_LATITUDE_DEG
    from .observe.atmosphere import atm_table
    from .observe.simulate import MIN_ELEVATION_DEG

    el_min = max(MIN_ELEVATION_DEG, math.degrees(math.asin(1.0 / float(atm_table()["airmass"][-1]))))
    el = 90.0 - abs(sc.dec_deg - ALMA_LATITUDE_DEG)
    if el < el_min:
        raise ValueError(f"dec_deg = {sc.dec_deg:g}: the source transits at {el:.3g} deg elevation at ALMA, below "
                         f"{el_min:.3g} deg (the lowest the noise model covers)")
    noise.system_temperature(sc.freq_ghz, sc.pwv_mm, el, sc.trx)


def _check_frequencies(sc: dict) -> None:
    """Each frequency inside an ALMA band (unless ``allow_any_frequency`` with a receiver temperature
    ``trx`` in K); no two closer than MIN_FREQ_SEPARATION_GHZ or with the same output tag f"{f:g}GHz"."""
    from .observe import noise

    freqs = sc["freq_ghz"]
    if sc["allow_any_frequency"] and isinstance(sc["trx"], str):
        raise ValueError("scene.allow_any_frequency: needs a receiver temperature scene.trx in K (the CASA tables "
                         f"{sc['trx']!r} hold ALMA's receivers only)")
    if not sc["allow_any_frequency"]:
        for i, f in enumerate(freqs):
            try:
                noise.check_in_band(f, hint="set scene.allow_any_frequency = true and scene.trx in K to observe "
                                            "anyway")
            except ValueError as exc:
                raise ValueError(f"scene.freq_ghz[{i}]: {exc}") from None
    for i, f in enumerate(freqs):
        for j in range(i):
            g = freqs[j]
            if abs(f - g) < MIN_FREQ_SEPARATION_GHZ or f"{f:g}" == f"{g:g}":
                raise ValueError(f"scene.freq_ghz: {g!r} and {f!r} GHz are the same observation (closer than "
                                 f"{MIN_FREQ_SEPARATION_GHZ:g} GHz; outputs are tagged {f:g}GHz); list each once")


def read_toml(source) -> dict:
    """The TOML document at ``source`` (a path), with clear errors for a missing file or bad TOML."""
    path = pathlib.Path(source)
    if not path.is_file():
        raise ValueError(f"config: file {str(source)!r} not found")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"config: {source}: invalid TOML ({exc})") from None


def load_config(source) -> dict:
    """Read and validate a TOML config (a path, or None for the default scene)."""
    return validate_config({} if source is None else read_toml(source))


# ------------------------------------------------------------------------------ scene
def pwv_for(freq_ghz, pwv_mm, freqs=None) -> float:
    """PWV [mm] of one frequency from a ``scene.pwv_mm`` setting: "paper" (Hall et al. 2016's
    value per band, DEFAULT_PWV_MM elsewhere), one number, or a list matching ``freqs``."""
    if pwv_mm == "paper":  # by ALMA band: 230 GHz is observed with band 6's 2.784 mm, like 220 GHz
        from .observe.noise import alma_band

        band = alma_band(freq_ghz)
        by_band = {alma_band(f): p for f, p in PAPER_PWV_MM.items()}
        return by_band.get(band, DEFAULT_PWV_MM) if band is not None else DEFAULT_PWV_MM
    if isinstance(pwv_mm, list):
        return pwv_mm[list(freqs).index(freq_ghz)]
    return float(pwv_mm)


def scene_for(cfg, freq, mode=None):
    """The observe stage's ``Scene`` of a validated config at one frequency (``mode`` overrides scene.mode)."""
    from .observe import Scene

    s = cfg["scene"]
    return Scene(freq_ghz=freq, array=s["array"], time_s=s["time_s"],
                 pwv_mm=pwv_for(freq, s["pwv_mm"], s["freq_ghz"]), dec_deg=s["dec_deg"],
                 weighting=s["weighting"], mode=mode or s["mode"], distance_pc=s["distance_pc"],
                 trx=s.get("trx", "casa6.7"), clean_threshold_rms=s.get("clean_threshold_rms", 3.0),
                 clean_niter=s.get("clean_niter", 100000),
                 clean_mask_arcsec=None if s.get("clean_mask_arcsec", "auto") == "auto" else s["clean_mask_arcsec"],
                 deconvolver=s.get("deconvolver", "hogbom"), scales=tuple(s.get("scales", (0.0, 1.0, 3.0))),
                 cyclefactor=s.get("cyclefactor", 1.0))


# ------------------------------------------------------------------- generated documents
TOML_HEADER = """\
# The built-in default scene of `sgdisc run` (the same as running it without a config):
# the disc of Hall et al. (2016) Fig. 6.8a at 140 pc, observed at 220 and 680 GHz with C40-8 for 1 h.
#     sgdisc run examples/default_scene.toml --out run_default
# Every key is listed here with its default. Unknown keys, and bad values, are errors naming the key.
# Generated from the schema in sgdisc/config.py (python -m sgdisc.config --write); reference: docs/detect.md.
"""
DOCS_BEGIN = "<!-- config table: generated from sgdisc/config.py (python -m sgdisc.config --write) -->"
DOCS_END = "<!-- end of config table -->"


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def _bounds(k: Key) -> str:
    """The key's accepted values in words (the docs table)."""
    if k.kind == "bool":
        return "true / false"
    if k.kind == "string":
        return "non-empty string"
    parts = []
    if k.kind == "choice":
        parts.append(" / ".join(f"`{c}`" for c in k.choices))
    if k.lo is not None or k.hi is not None or k.positive or k.nonneg:
        num = "integer" if k.kind == "integer" else "number"
        lo = k.lo if k.lo is not None else 0 if k.nonneg else None
        fmt = lambda x: str(x) if isinstance(x, int) else f"{x:g}"  # noqa: E731
        rng = (f"[{fmt(lo)}, {fmt(k.hi)}]" if lo is not None and k.hi is not None else
               f">= {fmt(lo)}" if lo is not None else f"<= {fmt(k.hi)}" if k.hi is not None else "> 0")
        parts.append(f"{num} {rng}" + (f" {k.unit}" if k.unit else ""))
    parts += [f"`{w}`" for w in k.words]
    text = " or ".join(parts)
    if k.listed == "list":
        text = f"list of ({text})"
    elif k.listed == "or-list":
        text += ", or a list of them (one per frequency)"
    return text


def scene_toml() -> str:
    """examples/default_scene.toml: every key with its default and meaning (from ``SCHEMA``)."""
    lines = [TOML_HEADER]
    section = None
    for k in SCHEMA:
        if k.section != section:
            section = k.section
            lines.append(f"\n[{section}]")
        doc = k.doc.split("\n")
        doc[-1] += f" [{k.unit}]" if k.unit else ""  # the unit closes the comment
        first = f"{k.name} = {_toml_value(k.default)}"
        width = max(28, len(first) + 1)
        lines.append(f"{first:<{width}}# {doc[0]}")
        lines += [f"{'':<{width}}# {d}" for d in doc[1:]]
    return "\n".join(lines) + "\n"


def docs_table() -> str:
    """The key table of docs/detect.md ("Configuration"), between DOCS_BEGIN and DOCS_END."""
    rows = [DOCS_BEGIN, "", "| key | default | accepted | meaning |", "|---|---|---|---|"]
    for k in SCHEMA:
        where = k.name if k.section is None else f"[{k.section}] {k.name}"
        rows.append(f"| `{where}` | `{_toml_value(k.default)}` | {_bounds(k)} | {' '.join(k.doc.split())} |")
    return "\n".join(rows + ["", DOCS_END])


ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLE_TOML = ROOT / "examples" / "default_scene.toml"
DOCS_PAGE = ROOT / "docs" / "detect.md"


def _docs_with_table(text: str) -> str:
    a, b = text.index(DOCS_BEGIN), text.index(DOCS_END) + len(DOCS_END)
    return text[:a] + docs_table() + text[b:]


def main(argv=None) -> int:
    """``python -m sgdisc.config [--write]``: check (or rewrite) the generated example and docs table."""
    import sys

    argv = sys.argv[1:] if argv is None else argv
    stale = [p for p, want in ((EXAMPLE_TOML, scene_toml()), (DOCS_PAGE, _docs_with_table(DOCS_PAGE.read_text())))
             if p.read_text() != want]
    if "--write" in argv:
        EXAMPLE_TOML.write_text(scene_toml())
        DOCS_PAGE.write_text(_docs_with_table(DOCS_PAGE.read_text()))
        return 0
    for p in stale:
        print(f"{p.relative_to(ROOT)}: out of date with sgdisc/config.py (python -m sgdisc.config --write)")
    return 1 if stale else 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
