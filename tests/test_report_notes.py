"""The notes' sentences: notes.yaml, shipped beside the report's modules, holds every sentence the code asks for and
none it does not; each fills in its named fields only."""

from __future__ import annotations

import re
import string
from pathlib import Path

import pytest

from dvl_deeponet.report import nav
from dvl_deeponet.report.sentences import sentence, sentences

REPO = Path(__file__).resolve().parents[1]
REPORT = REPO / "dvl_deeponet" / "report"
ASKED = re.compile(r"""sentence\(\s*["']([\w.]+)["']""")  # sentence("beyond.coverage", ...) in the code


def leaves(section: dict, prefix: str = "") -> dict[str, str]:
    """Every sentence of a section by its dotted key."""
    found = {}
    for name, value in section.items():
        key = f"{prefix}{name}"
        found |= leaves(value, f"{key}.") if isinstance(value, dict) else {key: value}
    return found


def test_every_sentence_is_text_with_named_fields_only():
    for key, text in leaves(sentences()).items():
        assert isinstance(text, str) and text == text.strip() or key == "loto.chosen_worse", key
        fields = [field for _, field, _, _ in string.Formatter().parse(text) if field is not None]
        assert all(re.fullmatch(r"[a-z_][a-z0-9_]*", field) for field in fields), (key, fields)  # no {} nor {0}
        assert "  " not in text, key  # a folded line that kept its indentation


def test_the_code_asks_for_every_sentence_and_only_those():
    asked = {key for path in REPORT.rglob("*.py") for key in ASKED.findall(path.read_text(encoding="utf-8"))}
    written = set(leaves(sentences()))
    assert asked <= written, asked - written
    # nav.select is read as a whole (the rules' names and how each picks).
    assert written - asked == {f"nav.select.{rule}" for rule in nav.SELECT}


def test_a_sentence_fills_in_its_fields():
    assert sentence("beyond.coverage", splits="S1, S2") == (
        "These runs cover S1, S2: 'every split' means these, not S1, S2, S3.")
    assert sentence("nav.chosen_drift", ratio=1.234, metres=12.34, ls_metres=10.0) == (
        "; its mean validation drift 1.23 × LS (12.3 m, LS 10.0 m)")
    with pytest.raises(KeyError):
        sentence("beyond.coverage")  # a field left empty is an error, not '{splits}' in a table's notes
    with pytest.raises(KeyError):
        sentence("beyond.no_such_sentence")


def test_the_templates_ship_with_the_package():
    [listed] = re.findall(r'^"dvl_deeponet\.report" = \[(.*?)\]', (REPO / "pyproject.toml").read_text(), re.M)
    shipped = set(re.findall(r'"([^"]+)"', listed))
    data = {p.name for p in REPORT.iterdir() if p.is_file() and p.suffix != ".py"}
    assert data <= shipped, f"add {data - shipped} to [tool.setuptools.package-data] of pyproject.toml"
