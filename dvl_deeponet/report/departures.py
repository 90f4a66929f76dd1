"""Where runs depart from the paper's setup (paper_setup.yaml): every table's Setup column and its warning."""

from __future__ import annotations

import pandas as pd

from .escape import Markdown, markdown_cell
from .paper import setup
from .sentences import sentence
from .specs import trained

PAPER = "paper"  # the Setup cell of a row whose runs used the paper's setup


def describe(runs: pd.DataFrame, varies: tuple[str, ...] = ()) -> str:
    """The Setup cell of one estimator's runs: 'paper', or e.g. '3 epochs (paper 100); 2 seeds (protocol 5)'."""
    spec = setup()
    learned = bool(trained(runs).any())
    flags = [_setting_flag(runs, setting) for name, setting in spec["settings"].items()
             if name not in varies and (learned or not setting.get("learned"))]  # a swept setting is no departure
    flags += _protocol_flags(runs, spec) if learned else []
    return "; ".join(flag for flag in flags if flag) or PAPER


def _setting_flag(runs: pd.DataFrame, setting: dict) -> str:
    """How one estimator's runs depart from one setting of paper_setup.yaml, e.g. '3 epochs (paper 100)'; '' where
    they do not, where the setting is not theirs (models, variants) or where they logged no such param."""
    present = {"models": set(runs.get("model", ())), "variants": set(runs.get("variant", ()))}
    column = f"params.{setting['param']}"
    if any(key in setting and not present[key] & set(setting[key]) for key in present) or column not in runs:
        return ""  # a param the runs did not log: logged before the setting existed, nothing to compare
    # Runs logged params as text: compare numbers, show them as logged.
    values = sorted({v for v in runs[column].dropna() if as_number(v) != setting["paper"]}, key=as_number)
    if not values:
        return ""
    shown = ", ".join(values)
    value = count(shown, setting["unit"]) if "unit" in setting else f"{setting['name']} = {shown}"
    return f"{value} (paper {setting['paper']})"


def _protocol_flags(runs: pd.DataFrame, spec: dict) -> list[str]:
    """How learned runs depart from the seed protocol of paper_setup.yaml: fewer seeds, stopped early."""
    flags = []
    seeds = runs["seed"].nunique() if "seed" in runs else len(runs)
    if seeds < spec["seeds"]:
        flags.append(f"{count(str(seeds), 'seed')} (protocol {spec['seeds']})")
    stopping = f"params.{spec['early_stopping']}"
    if stopping in runs and runs[stopping].notna().any():
        flags.append("early stopping")
    return flags


def as_number(text: str) -> float:
    """A logged param as a number (infinite for one that is none, e.g. 'None')."""
    try:
        return float(text)
    except ValueError:
        return float("inf")


def count(values: str, unit: str) -> str:
    """'1 epoch', '3 epochs', '1, 3 epochs'."""
    return f"{values} {unit}" if values == "1" else f"{values} {unit}s"


def departures(setups: pd.Series) -> list[str]:
    """Every departure among a table's Setup cells, once each, in the rows' order."""
    return list(dict.fromkeys(f for cell in setups.dropna() if cell and cell != PAPER for f in cell.split("; ")))


def warning(flags: list[str]) -> Markdown:
    """The line above a table whose rows depart from the paper's setup, in Markdown (its flags hold the runs'
    params as logged: escaped)."""
    return Markdown(sentence("setup.warning", flags=markdown_cell("; ".join(flags))))


def note() -> str:
    """What the Setup column says, from paper_setup.yaml."""
    spec = setup()
    settings = [f"{s.get('name') or s['unit'] + 's'} {s['paper']}"
                + "".join(f" (only {', '.join(s[k])})" for k in ("models", "variants") if k in s)
                for s in spec["settings"].values()]
    return sentence("setup.note", paper=PAPER, settings=", ".join(settings), seeds=spec["seeds"])


def cell(setup_text) -> str:
    """A Setup text cell: '--' for a row without runs."""
    return setup_text if isinstance(setup_text, str) and setup_text else "--"
