"""The blind-verdict wording of experiments/detect_paper_{verdicts,figures}.py (the paper-figure remakes):
FAPs below blind.FAP_FLOOR are shown as "< 1e-12", the observer's claim follows the blind block
(detected / p_detected / status), never the oracle S/N."""

import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "experiments"))


@pytest.fixture(scope="module")
def F():
    import detect_paper_figures

    return detect_paper_figures


def _blind(fap, method, detected, p, status="ok", n_null=200, n_real=100):
    return {"statistic": 5.0, "false_alarm_probability": fap, "detected": detected, "p_detected": p,
            "p_detected_error": 0.05, "best_m": 10, "status": status, "method": method, "n_null": n_null,
            "n_real": n_real, "best_template": {"pitch_deg": -21.0}}


def _obs(b, snr=100.0):
    return {"blind": b, "snr_spiral": snr, "p_detect_spiral": 1.0, "spiral_check_noisy": {"detected": True}}


def test_fap_text_floor_and_empirical(F):
    from sgdisc import blind

    floor = _blind(blind.FAP_FLOOR, "uv mode: ...; FAP gumbel-floor (Gumbel fit)", True, 1.0)
    assert F.fap_text(floor) == "< 1e-12"
    assert F.fap_text(_blind(0.2985, "uv mode: ...; FAP empirical ((1 + k)/(n_null + 1))", False, 0.1)) == "0.3"
    assert F.blind_short(floor) == "blind: FAP < 1e-12, p=1.00 (m=10)"
    # a cut sample (--n-null / --n-real) is marked in the title
    cut = _blind(0.2985, "FAP empirical", False, 0.1, n_null=100, n_real=50)
    assert F.blind_short(cut) == "blind: not detected, FAP 0.3, p=0.10 [n 100/50]"


def test_observer_claim_follows_the_blind_block_not_the_oracle(F):
    # a huge oracle S/N with a blind non-detection: the observer claims nothing
    assert F.observer_claim(_obs(_blind(0.3, "FAP empirical", False, 0.2), snr=500.0)) == "no spiral detection"
    assert F.observer_claim(_obs(_blind(1e-4, "FAP gumbel", True, 0.3))) == "spirals detected (lucky: p<0.5)"
    assert F.observer_claim(_obs(_blind(1e-4, "FAP gumbel", True, 0.9))) == "spirals detected (robust)"
    nr = _blind(None, "too small", False, 0.0, status="not resolved")
    assert F.observer_claim(_obs(nr)) == "arms not resolved: no claim"
    assert F.blind_short(None) == "blind: off"
    row = F.blind_row(_obs(_blind(1e-4, "FAP gumbel", True, 0.9)))
    assert row["blind_detected"] is True and row["blind_best_pitch_deg"] == -21.0
