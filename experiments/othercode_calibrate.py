"""Calibrate the Monte Carlo loop's model discrepancy on data sgdisc did not make, and check it
by leaving one dataset out (docs/fit.md, "Uncertainties that cover the truth").

Input: experiments/othercode_cli.json (experiments/othercode_cli.py: the whole `sgdisc fit` with
the loop on the Hyperion + CASA cases). The calibration set is every fit of a preset to its own
data (the other preset's fits measure the preset systematic, quoted separately). For each fit i
and parameter (log Mdot [dex]; R_out as a fraction of the truth): r_i = fit - truth and
s_i^2 = statistical^2 + Monte Carlo^2 + loop^2 (the loop's own error budget, without a model
term). The model discrepancy sigma_model is the root of

    mean_i r_i^2 / (s_i^2 + sigma_model^2) = 1

(0 where the s_i explain the residuals), so that r_i / sqrt(s_i^2 + sigma_model^2) has unit mean
square over the calibration set (:func:`sigma_model`; until session 12 the method of moments
max(0, mean(r^2 - s^2)), which one fit with a large s_i drove to 0 for R_out). In-sample that holds
by construction; the check is leave-one-out: sigma_model from the other fits, and whether |r_i| <= sqrt(s_i^2 + sigma_(-i)^2).
With a handful of datasets it is a rough number, and the table says how many.

Writes sgdisc/data/fit/model_discrepancy.json (read by sgdisc.fit_mc.model_discrepancy, so that
`sgdisc fit` adds it to the loop's error budget) and prints the table.

    python3 experiments/othercode_calibrate.py [--check]

--check: recompute and compare with the committed file (exit 1 if they differ).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
FITS = ROOT / "experiments" / "othercode_cli.json"
TARGET = ROOT / "sgdisc" / "data" / "fit" / "model_discrepancy.json"
DISC = ROOT / "experiments" / "othercode_discrepancy.json"
PARAMS = ("log_mdot", "r_out_au")
# Datasets remade with 4x Hyperion's packets per Lucy iteration (session 15: experiments/othercode_data.py
# REMADE_FROM; experiments/othercode_packets.py): the originals' under-sampled interiors read up to
# 1.6x cold, so where the remake is committed it replaces the original in the calibration (the
# originals' runs stay in othercode_cli.json and othercode_discrepancy.json for the record)
sys.path.insert(0, str(ROOT / "experiments"))
from othercode_data import REMADE_FROM  # noqa: E402

SUPERSEDED_BY = {old: new for new, old in REMADE_FROM.items()}


def superseded(cases) -> set:
    """The cases in ``cases`` whose remake is in ``cases`` too."""
    cases = set(cases)
    return {c for c, new in SUPERSEDED_BY.items() if c in cases and new in cases}


def residuals(row: dict, name: str) -> tuple[float, float]:
    """(r, s) of one fit: fit - truth and the loop's own error without a model term (log Mdot in
    dex; R_out as a fraction of the truth)."""
    e = row["error_budget"][name]
    s = math.sqrt(e["statistical"] ** 2 + e["monte_carlo"] ** 2 + e["loop"] ** 2)
    if name == "r_out_au":
        r0 = row["truth"]["r_out_au"]
        return row["params"]["r_out_au"] / r0 - 1.0, s / r0
    return row["params"]["log_mdot"] - row["truth"]["log_mdot"], s


def sigma_model(pairs) -> float:
    """The model discrepancy that gives the normalised residuals unit mean square,

        mean_i r_i^2 / (s_i^2 + sigma^2) = 1,

    (the Paule & Mandel 1982 estimator of a between-method variance, J. Res. NBS 87, 377, with the
    known truth as the reference value), solved by bisection in sigma^2; 0 where the s_i alone
    already explain the residuals (mean r^2/s^2 <= 1). With per-fit errors of very different sizes
    it is what the calibration needs; the method of moments mean(r^2 - s^2) is not (one fit with a
    large s_i can drive it to 0 while the others are many sigma out)."""
    pairs = [(float(r), float(s)) for r, s in pairs]
    if not pairs:
        return float("nan")

    def excess(v):  # mean r^2 / (s^2 + v) - 1, decreasing in v
        return sum(r * r / (s * s + v) if s * s + v > 0 else (math.inf if r else 0.0) for r, s in pairs) / len(pairs) - 1.0

    if excess(0.0) <= 0.0:
        return 0.0
    lo, hi = 0.0, max(r * r for r, _ in pairs) + 1e-300
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if excess(mid) > 0.0 else (lo, mid)
    return math.sqrt(0.5 * (lo + hi))


def calibrate(rows: list) -> dict:
    own = [r for r in rows if r["preset"] == r["truth_preset"] and r.get("error_budget")]
    out = {"sigma": {}, "datasets": [], "leave_one_out": {}, "n": len(own)}
    for name in PARAMS:
        pairs = [residuals(r, name) for r in own]
        out["sigma"][name] = sigma_model(pairs)
        inside = 0
        for i, (r, s) in enumerate(pairs):
            sl = sigma_model(p for j, p in enumerate(pairs) if j != i) if len(pairs) > 1 else float("nan")
            tot = math.sqrt(s * s + sl * sl) if math.isfinite(sl) else float("nan")
            inside += int(abs(r) <= tot)
            out["datasets"].append({"case": own[i]["case"], "preset": own[i]["preset"], "parameter": name,
                                    "residual": r, "loop_sigma": s, "sigma_model_without_it": sl,
                                    "z_leave_one_out": r / tot if tot > 0 else float("nan")})
        out["leave_one_out"][name] = {"inside_1sigma": inside, "of": len(pairs)}
    return out


def patterns_check(rows: list, disc: dict) -> dict:
    """The radiative-transfer systematic from the measured brightness errors (sgdisc.fit_mc.discrepancy_shifts;
    experiments/othercode_discrepancy.py): each dataset's axisymmetric ratio Hyperion / sgdisc full
    model at the truth, stored as a pattern (`sgdisc fit` redoes its last refit under each and quotes
    the shifts), and the leave-one-out check of it as an error: for fit i, sigma_i = the rms of the
    shifts the other datasets' patterns make on it (at its truth), and whether
    |r_i| <= sqrt(s_i^2 + sigma_i^2). (3 of 5 for log Mdot, as the pooled sigma_model: it is not
    used as the budget's model term.)"""
    own = {r["case"]: r for r in rows if r["preset"] == r["truth_preset"] and r.get("error_budget")}
    pats = {c: {"r_au": [round(x, 4) for x in v["ratio_profile"]["r_au"]],
                "ratio": [round(x, 5) for x in v["ratio_profile"]["ratio"]], "preset": v["preset"]}
            for c, v in sorted(disc.items())}
    out = {"patterns": pats, "datasets": [], "leave_one_out": {}}
    for name, key in (("log_mdot", "dlog_mdot"), ("r_out_au", "dr_out_rel")):
        inside, n = 0, 0
        for c, v in sorted(disc.items()):
            if c not in own:
                continue
            r, s = residuals(own[c], name)
            missing = set(pats) - set(v["cross_patterns"])
            if missing:
                raise ValueError(f"case {c}: no shift under the patterns of {sorted(missing)} in {DISC.name}: "
                                 "rerun experiments/othercode_discrepancy.py on every case")
            others = [x[key] for j, x in v["cross_patterns"].items() if j != c and j in pats]
            sig = math.sqrt(sum(x * x for x in others) / len(others)) if others else float("nan")
            tot = math.sqrt(s * s + sig * sig)
            inside += int(abs(r) <= tot)
            n += 1
            out["datasets"].append({"case": c, "preset": v["preset"], "parameter": name, "residual": r, "loop_sigma": s,
                                    "sigma_patterns_without_it": sig, "own_pattern_shift": v["cross_patterns"][c][key],
                                    "refit_from_truth": v["refit_from_truth"][key],
                                    "z_leave_one_out": r / tot if tot > 0 else float("nan")})
        out["leave_one_out"][name] = {"inside_1sigma": inside, "of": n}
    return out


def build() -> dict:
    rows = json.loads(FITS.read_text())
    old = superseded(r["case"] for r in rows)
    rows = [r for r in rows if r["case"] not in old and r.get("correction", "image") == "image" and r.get("n_sub", 3) == 3]
    image = calibrate(rows)
    image["superseded"] = {c: SUPERSEDED_BY[c] for c in sorted(old)}
    if DISC.exists():  # the measured brightness errors (experiments/othercode_discrepancy.py)
        disc = json.loads(DISC.read_text())
        gone = superseded(disc)
        image["brightness_errors"] = patterns_check(rows, {c: v for c, v in disc.items() if c not in gone})
    return {"made_by": "experiments/othercode_calibrate.py",
            "source": "experiments/othercode_cli.json: `sgdisc fit --uv` with the Monte Carlo loop on "
                      "tests/data/othercode (Hyperion 0.9.11 temperatures and images, CASA 6.7 simobserve); "
                      "experiments/othercode_discrepancy.json: the measured brightness errors at the truth",
            "units": {"log_mdot": "dex", "r_out_au": "fraction of R_out"},
            "corrections": {"image": image}}  # the command's defaults


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true")
    a = ap.parse_args(argv)
    doc = build()
    c = doc["corrections"]["image"]
    print(f"calibration set: {c['n']} fits of a preset to its own data")
    print("case  preset     parameter   fit - truth   loop 1 sigma   sigma_model (without it)   z (leave one out)")
    for d in c["datasets"]:
        print(f"  {d['case']}   {d['preset']:9s}  {d['parameter']:9s}  {d['residual']:+10.4f}   {d['loop_sigma']:10.4f}"
              f"     {d['sigma_model_without_it']:10.4f}                 {d['z_leave_one_out']:+6.2f}")
    for n in PARAMS:
        lo = c["leave_one_out"][n]
        print(f"sigma_model({n}) = {c['sigma'][n]:.4f}; leave-one-out: {lo['inside_1sigma']} of {lo['of']} inside 1 sigma")
    be = c.get("brightness_errors")
    if be:
        print("the radiative-transfer systematic: sigma from the other datasets' measured brightness errors (quoted by sgdisc fit beside the budget, not in it):")
        print("case  preset     parameter   fit - truth   loop 1 sigma   sigma (other patterns)   own pattern   z (leave one out)")
        for d in be["datasets"]:
            print(f"  {d['case']}   {d['preset']:9s}  {d['parameter']:9s}  {d['residual']:+10.4f}   {d['loop_sigma']:10.4f}"
                  f"     {d['sigma_patterns_without_it']:10.4f}            {d['own_pattern_shift']:+8.4f}       "
                  f"{d['z_leave_one_out']:+6.2f}")
        for n in PARAMS:
            lo = be["leave_one_out"][n]
            print(f"  {n}: leave-one-out {lo['inside_1sigma']} of {lo['of']} inside 1 sigma")
    if a.check:
        old = json.loads(TARGET.read_text())
        same = json.dumps(old, sort_keys=True) == json.dumps(doc, sort_keys=True)
        print("committed file matches" if same else "committed file DIFFERS")
        return 0 if same else 1
    TARGET.parent.mkdir(parents=True, exist_ok=True)
    TARGET.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {TARGET.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
