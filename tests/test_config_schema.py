"""The scene config's schema is declared once (sgdisc.config.SCHEMA): the defaults, the validation
messages, examples/default_scene.toml and the key table of docs/detect.md all come from it."""

import math
import pathlib
import tomllib

import pytest

from sgdisc import config, pipeline

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_example_config_is_generated_from_the_schema():
    text = (ROOT / "examples" / "default_scene.toml").read_text()
    assert text == config.scene_toml(), "examples/default_scene.toml is stale: python -m sgdisc.config --write"
    assert config.validate_config(tomllib.loads(text)) == config.default_config()


def test_docs_table_is_generated_from_the_schema():
    page = (ROOT / "docs" / "detect.md").read_text()
    a, b = page.index(config.DOCS_BEGIN), page.index(config.DOCS_END) + len(config.DOCS_END)
    assert page[a:b] == config.docs_table(), "docs/detect.md's config table is stale: python -m sgdisc.config --write"
    for k in config.SCHEMA:  # one row per key
        assert page[a:b].count(f"`{k.name if k.section is None else f'[{k.section}] {k.name}'}`") == 1, k.where
    assert config.main([]) == 0


def test_schema_is_the_config_and_every_key_is_documented():
    assert pipeline.DEFAULT_CONFIG is config.DEFAULT_CONFIG and pipeline.validate_config is config.validate_config
    keys = [(None, k) for k in config.TOP_LEVEL] + [(s, k) for s in config.SECTIONS for k in config.DEFAULT_CONFIG[s]]
    assert keys == [(k.section, k.name) for k in config.SCHEMA]
    for k in config.SCHEMA:
        assert k.doc.strip(), k.where
        assert k.check(k.default) == k.default, k.where  # the defaults pass their own checks
    for (sec, name), (lo, hi) in config.RANGES.items():
        k = next(x for x in config.SCHEMA if (x.section, x.name) == (sec, name))
        assert k.physical and (lo, hi) == (k.lo, k.hi) and lo < hi


def _doc(k, v):
    return {k.name: v} if k.section is None else {k.section: {k.name: v}}


@pytest.mark.parametrize("k", [k for k in config.SCHEMA if k.lo is not None or k.hi is not None],
                         ids=lambda k: k.where)
def test_bounds_are_enforced_with_the_schema_message(k):
    # just outside each bound: refused in one line naming the key (a list key names its element)
    where = f"{k.where}[0]" if k.listed == "list" else k.where
    for bound, step, word in ((k.lo, -1, ">="), (k.hi, +1, "<=")):
        if bound is None:
            continue
        v = bound + step if k.kind == "integer" else bound + step * max(abs(bound) * 1e-6, 1e-9)
        with pytest.raises(ValueError) as e:
            config.validate_config(_doc(k, [v] if k.listed == "list" else v))
        msg = str(e.value)
        assert msg.startswith(f"{where}: must be {word} {bound}") or msg.startswith(f"scene.{k.name}:"), msg
    inside = k.lo if k.lo is not None else k.hi
    if k.section != "scene" and not (k.section == "disc" and k.name in ("r_out_au", "r_in_au")):
        assert config.validate_config(_doc(k, inside))  # the bound itself is accepted (inclusive)


@pytest.mark.parametrize("k", [k for k in config.SCHEMA if k.kind in ("choice", "bool", "string")],
                         ids=lambda k: k.where)
def test_wrong_kinds_are_refused_naming_the_key(k):
    bad = {"choice": "no-such-choice", "bool": "yes", "string": ""}[k.kind]
    with pytest.raises(ValueError) as e:
        config.validate_config(_doc(k, bad))
    assert str(e.value).startswith(f"{k.where}:")
    if k.kind == "choice":
        assert str(list(k.choices)) in str(e.value)


def test_numbers_must_be_finite_numbers():
    for v in (math.nan, math.inf, True, "1.0"):
        with pytest.raises(ValueError, match=r"^star\.mass_msun: must be (finite|a number)"):
            config.validate_config({"star": {"mass_msun": v}})
