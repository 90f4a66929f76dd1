"""The beyond study's notes: the definitions of its columns, then per scenario who meets the target and which
estimator validation picks; the sentences are those of notes.yaml (section beyond)."""

from __future__ import annotations

import pandas as pd

from .. import nav
from ..aggregate import DRIFT_NOTE, LS_UNDEFINED
from ..scenarios import scenarios_in
from ..sentences import sentence
from .beyond_cells import verdict, worse_cell
from .beyond_numbers import SPLITS, beyond_rows, beyond_splits, scenario_scores, split_means, target_text


def beyond_notes(table: pd.DataFrame, rule: str = "vrmse") -> list[str]:
    """The notes under the study's tables.

    Args:
        table: the rows of beyond_numbers.beyond_table.
        rule: how validation picks (select=vrmse|drift|both, nav.SELECT).

    Returns:
        The definitions, the splits the runs cover where not S1-S3, a line per scenario on its target and its
        validation pick, and why reading the targets off the test columns is no model selection.
    """
    splits = beyond_splits(table)
    notes = _definitions(rule)
    if splits != SPLITS:
        notes.append(sentence("beyond.coverage", splits=", ".join(splits)))
    notes += [_scenario_line(table, variant, splits, rule) for variant in scenarios_in(table["variant"])]
    return [*notes, sentence("beyond.targets")]


def _definitions(rule: str) -> list[str]:
    """What the columns of both tables say."""
    drift_score = nav.drift_note(sentence("beyond.drift_score_over"))
    return [sentence("beyond.vrmse", ls_undefined=LS_UNDEFINED), sentence("beyond.ensemble"),
            sentence("beyond.drift", drift_note=DRIFT_NOTE), sentence("beyond.drift_score", drift_score=drift_score),
            sentence("beyond.worse_kf"), sentence("beyond.validation", rule=nav.rule_note(rule, "splits"))]


def _scenario_line(table: pd.DataFrame, variant: str, splits: list[str], rule: str) -> str:
    """One scenario's line: who meets its target on every split, then its validation pick or why there is none."""
    scored = [(estimator, rows) for v, estimator, rows, undefined in beyond_rows(table)
              if v == variant and not undefined]
    meeting = [estimator for estimator, rows in scored if verdict(rows, splits, False) == "yes"]
    met = sentence("beyond.met_by", estimators=", ".join(meeting)) if meeting else sentence("beyond.met_by_none")
    picked = [(estimator, rows) for estimator, rows in scored if rows["picked"].astype(bool).any()]
    if picked:
        pick = _chosen_line(*picked[0], variant, splits)
    else:
        pick = sentence("beyond.no_pick", rule=rule, why=nav.pick(scenario_scores(table, variant, splits), rule)[1])
    return sentence("beyond.scenario", variant=variant, target=target_text(variant), met=met, pick=pick)


def _chosen_line(estimator: str, rows: pd.DataFrame, variant: str, splits: list[str]) -> str:
    """The sentence on a scenario's validation pick: its validation scores, then its test scores."""
    means = split_means(rows, splits)
    tests = "; ".join(f"{s} {rows.loc[s, 'vrmse_mean']:.3f}" + _times_ls(rows.loc[s, "ratio_ls"], variant)
                      for s in splits)
    drift = ("" if pd.isna(means["nav_drift_ratio_mean"]) else sentence(
        "beyond.chosen_test_drift", drifts="; ".join(f"{s} {rows.loc[s, 'nav_drift_ratio_mean']:.2f}" for s in splits)))
    return sentence("beyond.chosen", estimator=estimator, val_vrmse=means["val_vrmse_mean"],
                    val_drift=nav.chosen_drift(means), tests=tests, worse=worse_cell(rows, splits),
                    verdict=verdict(rows, splits, False), test_drift=drift)


def _times_ls(ratio: float, variant: str) -> str:
    """' (0.52 × LS)' after a test VRMSE; '' under variant III, where LS is undefined, and without a ratio."""
    return "" if variant == "III" or pd.isna(ratio) else f" ({ratio:.2f} × LS)"
