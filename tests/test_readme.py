"""Every command and code block of README.md and of the docs pages runs as written, so none of them can rot.

The commands run in one fresh folder, README.md first, then the pages in the site's order (mkdocs.yml), with the
ids the earlier ones printed in place of `<run>` and the other placeholders; a command already run is not run
again. What is shortened, checked rather than run, or marked as needing a cluster or a server:
tests/markdown_commands.py. The setup and the test commands are what `.ci/run` runs, checked to be the same text.
"""

from __future__ import annotations

import pytest
from markdown_commands import ROOT, Runner, code_blocks, commands_of, pages

pytestmark = [pytest.mark.data, pytest.mark.slow]


def test_the_readme_has_the_blocks_this_test_runs():
    kinds = [block.kind for block in code_blocks("README.md")]
    assert kinds.count("shell") >= 4 and not any(block.needs for block in code_blocks("README.md"))


def test_the_setup_and_the_test_command_are_what_ci_runs():
    ci = (ROOT / ".ci" / "run").read_text()
    for path in pages():
        for block in code_blocks(path):
            for line in block.lines if block.kind == "shell" else ():
                if "pip install" in line:  # the setup: each step but the last, the main command, run below
                    for step in line.split(" && ")[:-1]:
                        if step.strip().startswith("pip install"):  # the default install, or an extra: not the
                            continue                                 # tests' (below), which .ci/run takes
                        assert step.strip() in ci, f"{block.where}: .ci/run does not run the setup step {step!r}"
    installs = [c for b in code_blocks("README.md") if b.kind == "shell" for c in commands_of(b)
                if c.startswith("pip install")]
    assert 'pip install -e ".[dev]"' in installs and '\npip install -e ".[dev]"\n' in ci  # what the tests need
    tests = [c for b in code_blocks("README.md") if b.kind == "shell" for c in commands_of(b)
             if c.startswith("python -m pytest")]
    assert tests == ["python -m pytest -q", "python -m pytest -q -m slow"]  # the fast set, the end-to-end set
    for command in tests:
        assert f"\n{command} --durations=25 || status=1\n" in ci, command
    for path in pages():  # the pages show no other test command than those two
        for block in code_blocks(path):
            if block.kind == "shell":
                assert {c for c in commands_of(block) if c.startswith("python -m pytest")} <= set(tests), block.where


def test_every_command_of_the_readme_and_the_docs_runs(tmp_path, akit_root, parse_cache, compose_cfg):
    runner = Runner(tmp_path, akit_root, parse_cache, compose_cfg)
    try:
        for path in pages():
            for block in code_blocks(path):
                runner.block(block)
    finally:  # the slowest commands, in the test's report (-rA, or on failure)
        for where, seconds in sorted(runner.seconds.items(), key=lambda item: -item[1])[:12]:
            print(f"{seconds:6.1f} s  {where[:150]}")
    assert set(runner.ids) >= {"variant=III split=S2", "variant=III split=S2 seed=1", "variant=I split=S1"}
    assert (tmp_path / "pred.csv").is_file() and (tmp_path / "ensemble.csv").is_file()
    assert (tmp_path / "out.csv").is_file() and runner.studies > 50
    assert any(line.startswith("docs/deploying.md") and line.endswith("python") for line in runner.ran), runner.ran
    assert len(runner.ran) >= 30, runner.ran
    # What is marked is what needs a cluster or a server, and nothing else.
    assert {m.split(" needs ")[1].split(":")[0] for m in runner.marked} <= {"cluster", "server"}, runner.marked
