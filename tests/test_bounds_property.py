"""Issue 14 property test: random and adversarial configs thrown at validate_config and at the
dry run's plan (in process). Each must end in a plan or in one ValueError line naming a key;
no other exception, no traceback."""

import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sgdisc import pipeline, plan

LIMITS = plan.Limits(max_bytes=16 * 2.0**30, max_time_s=6 * 3600.0, source="test")

ADVERSARIAL_NUMBERS = [0, -1, 1, 0.0, -0.0, 1e-300, 1e300, -1e300, math.inf, -math.inf, math.nan, 2**63, -(2**63),
                       10**30, 1e-12, 1e-6, 3.5, 35.0, 84.0, 116.0, 120.0, 220.0, 220.0001, 550.0, 680.0, 750.0,
                       950.0, 951.0, 89.0, 90.0, 1e5, 1e6, 1e12]
ADVERSARIAL_OTHER = ["", "paper", "auto", "C40-3", "C40-8", "C99-1", "briggs:0.5", "briggs:x", "natural", "beam",
                     "uv", "mcrt-2d", "max", "casa6.7", True, False, None, [], [220.0, 220.0], [220.0, 680.0],
                     [550.0], [1.0, 2.0], {"x": 1}]
number = st.one_of(st.sampled_from(ADVERSARIAL_NUMBERS), st.floats(allow_nan=True, allow_infinity=True),
                   st.integers(min_value=-(2**70), max_value=2**70))
value = st.one_of(number, st.sampled_from(ADVERSARIAL_OTHER), st.text(max_size=8),
                  st.lists(number, max_size=3))
SECTION_KEYS = [(sec, k) for sec, keys in pipeline.DEFAULT_CONFIG.items() if isinstance(keys, dict) for k in keys]
key = st.one_of(st.sampled_from(SECTION_KEYS), st.sampled_from(sorted(pipeline.RANGES)), st.tuples(st.sampled_from(list(pipeline.DEFAULT_CONFIG) + ["bogus"]),
                                                          st.text(min_size=1, max_size=6)))


def _in_range(sec, k):
    """Values inside the key's physical range (pipeline.RANGES), log-uniform where it spans decades."""
    lo, hi = pipeline.RANGES[(sec, k)]
    if isinstance(lo, int) and isinstance(hi, int):
        return st.integers(min_value=lo, max_value=min(hi, 10**7))
    if lo > 0 and hi / lo > 100:
        return st.floats(math.log10(lo), math.log10(hi)).map(lambda x: min(max(10.0**x, lo), hi))
    return st.floats(lo, hi)


@st.composite
def configs(draw):
    doc = {}
    for sec, k in draw(st.lists(key, max_size=4)):
        if (sec, k) in pipeline.RANGES and draw(st.booleans()):
            v = draw(_in_range(sec, k))  # inside the range: the plan must answer
        else:
            v = draw(value)
        if sec in pipeline.TOP_LEVEL:
            doc[sec] = v
        else:
            tbl = doc.setdefault(sec, {})
            if isinstance(tbl, dict):
                tbl[k] = v
    if draw(st.booleans()):  # a small, valid-looking scene so that some examples reach the plan
        doc.setdefault("scene", {}) if isinstance(doc.get("scene", {}), dict) else None
        if isinstance(doc.get("scene"), dict):
            doc["scene"].setdefault("array", "C40-3")
            doc["scene"].setdefault("freq_ghz", [345.0])
            doc["scene"].setdefault("time_s", 600.0)
    return doc


def _one_line(exc):
    msg = str(exc)
    assert msg and "\n" not in msg and ":" in msg, msg
    return msg


@settings(max_examples=100, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(configs())
def test_any_config_gives_a_plan_or_one_line(doc):
    try:
        cfg = pipeline.validate_config(doc)
    except ValueError as exc:
        _one_line(exc)
        return
    try:
        p = plan.plan_run(cfg, LIMITS)
    except ValueError as exc:
        _one_line(exc)
        return
    assert p.peak_bytes <= LIMITS.max_bytes and p.time_s <= LIMITS.max_time_s
    assert all(s.bytes >= 0 and s.time_s >= 0 and math.isfinite(s.bytes) for s in p.stages)
