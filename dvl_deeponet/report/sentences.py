"""The sentences of the report's notes: notes.yaml, shipped beside this module, filled in with str.format."""

from __future__ import annotations

from functools import cache
from importlib import resources

from omegaconf import OmegaConf


@cache
def sentences() -> dict:
    """notes.yaml as read from the package.

    Returns:
        Its sentences by section (a study, or the notes several studies share), then by name; a section may hold
        a section of its own (nav.select).
    """
    text = (resources.files(__package__) / "notes.yaml").read_text(encoding="utf-8")
    return OmegaConf.to_container(OmegaConf.create(text))


def sentence(key: str, **fields: object) -> str:
    """One sentence of notes.yaml, its fields filled in.

    Args:
        key: where it is in notes.yaml, its sections and its name joined by dots, e.g. 'beyond.coverage'.
        **fields: the value of each {name} in it; a format spec in the sentence ({value:.3f}) applies to its value.

    Returns:
        The sentence as it enters the notes: plain text, escaped by the writers for each format.
    """
    found = sentences()
    for part in key.split("."):
        found = found[part]
    return found.format(**fields)
