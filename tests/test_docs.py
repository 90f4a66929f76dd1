"""The README is a front door and the docs a site: short, no issue numbers, commit ids only beside what they
measured, every link whole (`mkdocs build --strict`), every command block one that tests/test_readme.py runs or
one marked as needing a cluster or a server."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from markdown_commands import COMMANDS, MARKER, NEEDS, ROOT, code_blocks, indented_commands, pages

ISSUE = re.compile(r"\bissues? \d+|#\d+|\bPR \d+", re.IGNORECASE)
HISTORY = re.compile(r"\bnot met\b|not re-measured", re.IGNORECASE)  # a page says what holds, not what was hoped
COMMIT = re.compile(r"\b(?=[0-9a-f]*\d)(?=[0-9a-f]*[a-f])[0-9a-f]{7,40}\b")


def text(path: str) -> str:
    return (ROOT / path).read_text()


def test_the_readme_is_a_front_door():
    assert len(text("README.md").splitlines()) <= 200, "README.md: more than 200 lines; the rest belongs in docs/"


@pytest.mark.parametrize("path", pages())
def test_no_page_names_an_issue_or_tells_history(path):
    lines = [f"{path}:{i}: {line}" for i, line in enumerate(text(path).splitlines(), 1)
             if ISSUE.search(line) or HISTORY.search(line)]
    assert not lines, "\n".join(lines)


def test_the_readme_names_a_commit_only_beside_what_was_measured_at_it():
    readme = text("README.md")
    stray = [m.group() for m in COMMIT.finditer(readme) if not readme[:m.start()].endswith("measured at ")]
    assert not stray, f"commit ids not written as 'measured at <id>': {stray}"


def test_the_readme_links_exist():
    for target in re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", text("README.md")):
        assert (ROOT / target).is_file(), f"README.md links to {target}, which does not exist"


@pytest.mark.parametrize("path", pages())
def test_every_command_block_is_one_the_readme_test_runs_or_is_marked(path):
    lines = text(path).splitlines()
    for i, line in enumerate(lines):  # a marker stands right above a fenced block, nowhere else
        if MARKER.match(line.strip()):
            following = next((other for other in lines[i + 1:] if other.strip()), "")
            assert following.startswith("```"), f"{path}:{i + 1}: a marker not right above a block"
    for block in code_blocks(path):
        assert block.needs in (None, *NEEDS), f"{block.where}: unknown marker needs: {block.needs}"
        if block.kind == "shell":
            for command in block.lines:
                assert command.split()[0].startswith(COMMANDS), f"{block.where}: {command!r} is no known command"
        else:
            assert block.needs is None, f"{block.where}: a marker on a block that is not a shell block"
    assert not indented_commands(path), f"{path}: commands in an indented block (lines {indented_commands(path)}): " \
                                        "fence them as ```bash so that the tests run them"


def test_the_site_builds_without_a_warning(tmp_path: Path):
    pytest.importorskip("mkdocs", reason="mkdocs is not installed (it comes with the dev extra)")
    pytest.importorskip("material", reason="mkdocs-material is not installed (it comes with the dev extra)")
    env = os.environ | {"NO_MKDOCS_2_WARNING": "1"}  # Material's notice of its successor: no warning of ours
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site"),
                           "--config-file", str(ROOT / "mkdocs.yml")], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "WARNING" not in done.stderr, done.stderr
    built = {p.relative_to(tmp_path / "site").as_posix() for p in (tmp_path / "site").rglob("index.html")}
    assert {"index.html", "guide/index.html", "results/index.html", "deploying/index.html",
            "troubleshooting/index.html", "speed/index.html", "design/index.html"} <= built


@pytest.mark.parametrize("path", [p for p in pages() if p.startswith("docs/")])
def test_every_list_of_a_page_is_one_mkdocs_renders(path):
    """Python-Markdown, unlike GitHub, takes a list that follows a paragraph without a blank line for its text."""
    lines, fenced, glued = text(path).splitlines(), False, []
    for i, line in enumerate(lines):
        fenced = fenced != line.startswith("```")
        previous = lines[i - 1] if i else ""
        if (not fenced and re.match(r"(- |\d+\. )", line) and previous.strip()
                and not re.match(r"(- |\d+\. |  |\|)", previous)):
            glued.append(f"{path}:{i + 1}: {line[:60]}")
    assert not glued, "a list without a blank line before it:\n" + "\n".join(glued)


@pytest.mark.parametrize("path", [p for p in pages() if p.startswith("docs/")])
def test_no_page_escapes_a_pipe(path):
    """Python-Markdown's tables take a pipe inside a code span as text, and show the backslash of `\\|`."""
    escaped = [i for i, line in enumerate(text(path).splitlines(), 1) if "\\|" in line]
    assert not escaped, f"{path}: `\\|` on lines {escaped}"
