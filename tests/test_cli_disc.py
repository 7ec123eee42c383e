"""The disc command line: JSON keys, exit codes and one-line errors on bad input."""

import json

import pytest

from sgdisc.cli import main


def test_disc_json(capsys):
    assert main(["disc", "--mdot", "2.8e-7", "--r-out", "100", "--preset", "hall2016", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("mdot_msun_yr", "r_out_au", "mstar_msun", "t_irr_k", "preset", "disc_mass_msun", "q",
                "fragments", "r_frag_au", "alpha_max", "n_radii"):
        assert key in out
    assert out["fragments"] is False and out["r_frag_au"] is None
    assert out["q"] == pytest.approx(0.158, rel=0.02)


def test_disc_fragmenting_json(capsys):
    assert main(["disc", "--mdot", "1e-5", "--r-out", "200", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["fragments"] is True and 1.0 < out["r_frag_au"] < 200.0


def test_max_mdot_json(capsys):
    assert main(["max-mdot", "--r-out", "100", "--preset", "hall2016", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["mdot_max_msun_yr"] == pytest.approx(2.8e-7, rel=0.15)


def test_summary_prints_no_nan(capsys):
    assert main(["disc", "--mdot", "1e-9", "--r-out", "300", "--t-irr", "50"]) == 0
    text = capsys.readouterr().out
    assert "nan" not in text.lower() and "irradiation-dominated" in text


@pytest.mark.parametrize(
    "argv, word",
    [
        (["disc", "--mdot", "-1e-7", "--r-out", "100"], "mdot"),
        (["disc", "--mdot", "nan", "--r-out", "100"], "mdot"),
        (["disc", "--mdot", "1e-7", "--r-out", "0.5"], "r_out"),
        (["disc", "--mdot", "1e-7", "--r-out", "100", "--t-irr", "-5"], "t_irr"),
        (["disc", "--mdot", "1e-7", "--r-out", "100", "--preset", "nope"], "preset"),
        (["max-mdot", "--r-out", "inf"], "r_out"),
    ],
)
def test_bad_input_one_line_error(argv, word, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and word in err and "nan" not in err.lower()
