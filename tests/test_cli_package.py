"""The command line is one package (sgdisc.cli): one module per command, the old module names
are aliases of them, and every command is registered once."""

import importlib
import tomllib
import pathlib
import warnings

import pytest

from sgdisc import cli
from sgdisc.cli import common

OLD = {"sgdisc.disc_cli": "sgdisc.cli.disc", "sgdisc.observe.cli": "sgdisc.cli.observe",
       "sgdisc.scan_cli": "sgdisc.cli.scan", "sgdisc.run_cli": "sgdisc.cli.run"}


@pytest.mark.parametrize("old, new", sorted(OLD.items()))
def test_old_module_names_are_the_new_modules(old, new):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        assert importlib.import_module(old) is importlib.import_module(new)


def test_every_command_once_even_with_old_names_listed(monkeypatch):
    monkeypatch.setattr(cli, "_SUBCOMMAND_MODULES", cli._SUBCOMMAND_MODULES + tuple(OLD))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert sorted(sub.choices) == sorted(set(cli._COMMAND_MODULE))
    for name, mod in cli._COMMAND_MODULE.items():
        assert mod in cli._SUBCOMMAND_MODULES, name


def test_console_script_is_the_package_main():
    scripts = tomllib.loads((pathlib.Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    target = scripts["project"]["scripts"]["sgdisc"]
    mod, func = target.split(":")
    assert getattr(importlib.import_module(mod), func) is cli.main


def test_error_convention_one_line_exit_2(capsys):
    assert cli.main(["disc", "--mdot", "1e-7", "--r-out", "nan", "--json"]) == 2
    out, err = capsys.readouterr()
    assert err.count("\n") == 1 and err.startswith("sgdisc disc: error: r_out")
    assert '"error"' in out
    assert common.error_key("scene.freq_ghz[1]: bad") == "scene.freq_ghz[1]"
    assert common.error_key("--n-radii: must lie") == "--n-radii"
