"""What a report writes from a store it cannot trust: every value (run tags, params, names) escaped for the format it
goes into (report/escape.py), and every artifact it reads checked, a malformed one one `error:` line naming the run
and the file (report/runs.py). The stores are built with MlflowClient, no training."""

from __future__ import annotations

import contextlib
import gzip
import io
import json
import re
import string
import subprocess
import sys
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import pytest
from conftest import call_main
from mlflow.tracking import MlflowClient

from dvl_deeponet.errors import DataError
from dvl_deeponet.report import escape
from dvl_deeponet.scoring.navigation import DRAW_COLUMNS, LS, navigation_metrics, navigation_table
from dvl_deeponet.scoring.predictions import PRED, TRUE

# The hostile names make long legends, for which matplotlib gives up on the constrained layout and says so.
pytestmark = pytest.mark.filterwarnings("ignore:constrained_layout not applied")

# ---------------------------------------------------------------- hostile values

# A display name that would run a shell command under `latex -shell-escape`, were it written raw.
SHELL = r"\immediate\write18{touch /tmp/pwned}"
# Everything else with a meaning somewhere: TeX's specials and ^^ codes, a Markdown table border, raw HTML, a link, a
# heading after a newline, mathtext that matplotlib cannot parse, a terminal escape sequence.
MIXED = "Net | B $\\frac{$ <b>bold</b> [link](http://example.com) _em_ *st* ^^5c ~ % & # [1cm]\n# head \x1b[31m"
SWEEP = "s|w\\input{/etc/passwd}"
KILLED = "\\def\\x{y} | \x1b]0;title\x07"
EPOCHS = "3 | \\catcode`\\^=7"  # a param the Setup column and the warning show as logged
NAMES = {"ls": SHELL, "deeponet": MIXED}

# What the report itself writes in LaTeX: its environment, and the escapes and symbols of escape.latex.
OWN_WORDS = {"begin", "end", "centering", "caption", "label", "footnotesize", "toprule", "midrule", "bottomrule",
             "textbackslash", "textasciicircum", "textasciitilde", "textless", "textgreater", "textbar", "pm",
             "times", "div", "leq", "geq", "frac", "textsuperscript"}
OWN_SYMBOLS = {"\\\\", "\\{", "\\}", "\\$", "\\&", "\\#", "\\%", "\\_"}
# What each TeX special must become (the spec, written out: not read from the code under test).
TEX = {"\\": r"\textbackslash{}", "{": r"\{", "}": r"\}", "$": r"\$", "&": r"\&", "#": r"\#", "%": r"\%",
       "_": r"\_", "^": r"\textasciicircum{}", "~": r"\textasciitilde{}"}


def control_sequences(tex: str) -> list[str]:
    """The control sequences TeX reads in `tex`, in order: a backslash and its letters (a control word), or a
    backslash and one other character (a control symbol)."""
    return [m[0] for m in re.finditer(r"\\(?:[A-Za-z]+|.)", tex, re.S)]


def assert_no_value_commands(tex: str) -> None:
    """Every control sequence in `tex` is one the report writes itself; no ^^ character code, no comment."""
    words = {s[1:] for s in control_sequences(tex) if s[1:].isalpha()}
    symbols = {s for s in control_sequences(tex) if not s[1:].isalpha()}
    assert words <= OWN_WORDS, words - OWN_WORDS
    assert symbols <= OWN_SYMBOLS, symbols - OWN_SYMBOLS
    assert "^^" not in tex and not re.search(r"(?<!\\)%", tex)


def untex(tex: str) -> str:
    """The characters escape.latex's output typesets, for text without the report's symbols (the inverse of TEX)."""
    inverse = {v: k for k, v in TEX.items()} | {r"\textless{}": "<", r"\textgreater{}": ">", r"\textbar{}": "|",
                                                 "{[}": "[", "{]}": "]"}
    return re.sub("|".join(map(re.escape, sorted(inverse, key=len, reverse=True))), lambda m: inverse[m[0]], tex)


# ---------------------------------------------------------------- the escaping functions


def test_latex_escapes_every_special_character():
    for char, escaped in TEX.items():
        assert escape.latex(char) == escaped, char
        assert escape.latex(f"a{char}b") == f"a{escaped}b", char
    printable = string.printable.replace("\x0b", "").replace("\x0c", "")
    for text in (printable, SHELL, MIXED, KILLED, EPOCHS, "\\" * 5 + "{{}}" + "^" * 4):
        out = escape.latex(text)
        assert_no_value_commands(out)
        assert "\n" not in out and "\r" not in out  # a blank line would end the tabular's paragraph
        assert untex(out) == escape.plain(text)  # every character kept, as itself
    assert r"\write18" not in escape.latex(SHELL) and r"\textbackslash{}write18" in escape.latex(SHELL)


def test_latex_keeps_the_reports_own_symbols_as_math():
    assert escape.latex("0.123 ± 0.004") == r"0.123 $\pm$ 0.004"
    assert escape.latex("Mean R²") == r"Mean $R^2$"
    assert escape.latex("Drift ≤ ½ LS ÷ 2 × 3") == r"Drift $\leq$ $\frac{1}{2}$ LS $\div$ 2 $\times$ 3"
    # A value that carries its own math is text: its $ escaped, the symbol still the report's.
    assert escape.latex("$x$ ± 1") == r"\$x\$ $\pm$ 1"


def test_latex_tables_escape_cells_columns_and_caption():
    from dvl_deeponet.report.writers import latex

    cells = pd.DataFrame({"Estimator": [SHELL, MIXED], "VRMSE | ±": ["0.1 ± 0.2", "[2pt] 50%"]})
    tex = latex(cells, f"Title {SHELL}", "tab:report_x y\\z")
    assert_no_value_commands(tex)
    assert r"\label{tab:report_x-y-z}" in tex and r"\caption{Title \textbackslash{}immediate" in tex
    assert r"0.1 $\pm$ 0.2" in tex and r"VRMSE \textbar{} $\pm$" in tex
    rows = [line for line in tex.splitlines() if line.endswith(r" \\")]
    assert [len(re.split(r"(?<!\\)&", row)) for row in rows] == [2, 2, 2]  # header and two rows, two cells each


def markdown_cells(line: str) -> list[str]:
    """The cells of a GitHub Markdown table row: split at each | that no backslash escapes (a \\\\ is one escaped
    backslash), the outer borders dropped."""
    cells, cell, i = [], "", 0
    while i < len(line):
        if line[i] == "\\" and i + 1 < len(line):
            cell, i = cell + line[i:i + 2], i + 2
            continue
        if line[i] == "|":
            cells.append(cell)
            cell = ""
        else:
            cell += line[i]
        i += 1
    cells.append(cell)
    return [c.strip() for c in cells[1:-1]]


def unmarkdown(text: str) -> str:
    """The characters Markdown shows for backslash-escaped text (CommonMark: a backslash before ASCII punctuation)."""
    return re.sub(r"\\([!-/:-@\[-`{-~])", r"\1", text)


def test_markdown_cells_escape_the_border_newlines_and_markup():
    from dvl_deeponet.report.writers import markdown

    values = [SHELL, MIXED, "a\\|b", "a\\", "|", "\n\n| x | y |\n|---|---|", "-- ", "0.1 ± 0.2"]
    table = markdown(pd.DataFrame({"Estimator | name": values, "n": [str(i) for i in range(len(values))]}))
    lines = table.splitlines()
    assert len(lines) == 2 + len(values)  # no value adds a line
    for line in [lines[0], *lines[2:]]:
        assert len(markdown_cells(line)) == 2, line
    shown = [unmarkdown(markdown_cells(line)[0]) for line in lines[2:]]
    assert shown == [escape.plain(v).strip() for v in values]  # each shows as its characters
    assert escape.markdown_cell("-- ") == "--" and "| -- |" in markdown(pd.DataFrame({"a": ["--"]}))


def test_markdown_paragraphs_open_no_block():
    for text, opened in [("# head", "\\# head"), ("- item", "\\- item"), ("1. item", "1\\. item"),
                         ("---", "\\---"), ("> quote", "\\> quote"), ("0.5 m", "0.5 m"), ("-x", "-x")]:
        assert escape.markdown_text(text) == opened, text
    own = escape.Markdown("**bold** ![fig](fig.png)")
    assert escape.markdown_text(own) == own  # the report's own Markdown is written as it is


def test_markdown_renders_values_as_text():
    markdown_it = pytest.importorskip("markdown_it")
    from dvl_deeponet.report.writers import markdown

    render = markdown_it.MarkdownIt("commonmark").enable(["table", "strikethrough"]).render
    html = render(markdown(pd.DataFrame({"Estimator": [MIXED, SHELL], "n": ["1", "2"]})) + "\n\n"
                  + escape.markdown_text(MIXED))
    assert html.count("<tr>") == 3 and html.count("<td>") == 4  # two rows of two cells
    for tag in ("<b>", "<a ", "<em>", "<strong>", "<h1>", "<s>", "<del>"):
        assert tag not in html, tag
    assert "&lt;b&gt;bold&lt;/b&gt;" in html and "[link](http://example.com)" in html


def test_figure_labels_are_never_mathtext(tmp_path):
    from dvl_deeponet.scoring.plots import plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1], label=escape.figure(MIXED))
    ax.set_title(escape.figure("$\\alpha$ and $"))
    ax.legend()
    fig.savefig(tmp_path / "fig.png")  # raw, $\frac{$ is a mathtext error: ValueError
    plt.close(fig)
    assert ax.get_legend().get_texts()[0].get_text() == escape.figure(MIXED)
    assert "\n" not in escape.figure(MIXED)


def test_console_text_sends_no_control_character():
    shown = escape.console(f"warning: {KILLED} {MIXED}")
    assert shown.isprintable() and "\\x1b" in shown and "\\n" in shown


# ---------------------------------------------------------------- a fake store


N = 12  # epochs per trajectory
SPLIT = {"test": [4, 5], "val": [2, 3]}  # S1's test and validation trajectories (conf/split/S1.yaml)


def predictions(subset: str, seed: int) -> pd.DataFrame:
    """A predictions table (what a run logs as <subset>_predictions.csv): a velocity and an error per seed."""
    frames = []
    for traj in SPLIT[subset]:
        k = np.arange(N, dtype=float)
        frame = pd.DataFrame({"trajectory": traj, "t": 100.0 + k})
        truth = np.stack([1.0 + 0.1 * np.sin(k + traj), 0.2 * np.cos(k), 0.05 + 0 * k], axis=1)
        frame[TRUE] = truth
        frame[PRED] = truth + 0.02 * (seed + 1) * np.sign(np.sin(3 * k + seed))[:, None]
        frames.append(frame)
    return pd.concat(frames, ignore_index=True)


def draws(seed: int) -> pd.DataFrame:
    """Drift draws (navigation.DRAW_COLUMNS) of two noise draws: the members' own v̂ and drift, LS the same for all."""
    frames = []
    for subset in ("val", "test"):
        for draw in range(2):
            frame = predictions(subset, seed).assign(subset=subset, draw=draw)
            frame[LS] = frame[TRUE].to_numpy() + 0.05 * (-1.0) ** (draw + np.arange(len(frame)))[:, None]
            for columns, estimate in ((["drift_n", "drift_e"], PRED), (["ls_drift_n", "ls_drift_e"], LS)):
                error = frame[estimate].to_numpy()[:, :2] - frame[TRUE].to_numpy()[:, :2]
                frame[columns] = pd.DataFrame(error, index=frame.index).groupby(frame["trajectory"]).cumsum()
            frame["distance_m"] = frame.groupby("trajectory").cumcount().astype(float)
            frames.append(frame)
    return pd.concat(frames, ignore_index=True)[DRAW_COLUMNS]


def vrmse(frame: pd.DataFrame) -> float:
    return float(np.sqrt(((frame[PRED].to_numpy() - frame[TRUE].to_numpy()) ** 2).sum(axis=1).mean()))


def artifacts(seed: int) -> dict[str, bytes]:
    """Every artifact the report reads of a run, as a run logs it."""
    test = predictions("test", seed)
    table = {"columns": ["trajectory", "vrmse"],
             "data": [[traj, vrmse(rows)] for traj, rows in test.groupby("trajectory")]}
    return {"test_predictions.csv": test.to_csv(index=False).encode(),
            "val_predictions.csv": predictions("val", seed).to_csv(index=False).encode(),
            "drift_draws.csv.gz": gzip.compress(draws(seed).to_csv(index=False).encode()),
            "test_trajectories.json": json.dumps(table).encode()}


def log_run(client: MlflowClient, experiment: str, folder: Path, tags: dict[str, str], seed: int,
            params: dict[str, str] | None = None, replaced: dict[str, bytes] | None = None) -> str:
    """One FINISHED run of the report's studies: its tags, params, metrics and artifacts (replaced: these files'
    bytes instead); returns its id."""
    run = client.create_run(experiment, tags={"variant": "I", "split": "S1", "window": "2", "seed": str(seed),
                                              **tags})
    run_id = run.info.run_id
    for key, value in (params or {}).items():
        client.log_param(run_id, key, value)
    found = draws(seed)
    metrics = {"test/vrmse": vrmse(predictions("test", seed)), "val/vrmse_best": vrmse(predictions("val", seed)),
               "test/vmae": 0.05, "test/r2": 0.9, "test/vaf": 90.0, "test/drift_pct": 1.0 + seed,
               **navigation_metrics(navigation_table(found), found)}
    client.log_batch(run_id, metrics=[mlflow.entities.Metric(k, float(v), 0, 0) for k, v in metrics.items()])
    files = folder / run_id
    files.mkdir(parents=True)
    for name, content in (artifacts(seed) | (replaced or {})).items():
        (files / name).write_bytes(content)
        client.log_artifact(run_id, str(files / name))
    # What mlflow.log_table sets: the report reads the trajectory table of the runs that list it.
    client.set_tag(run_id, "mlflow.loggedArtifacts", json.dumps([{"path": "test_trajectories.json",
                                                                   "type": "table"}]))
    client.set_terminated(run_id, "FINISHED")
    return run_id


def experiment(client: MlflowClient, root: Path, name: str, study: str = "beyond",
               replaced: dict[str, bytes] | None = None) -> list[str]:
    """An experiment `name` of LS (seed 0) and two DeepONet seeds of `study`, S1, variant I; replaced: the files of
    the second DeepONet seed, instead of what it would log. Returns the DeepONet runs' ids."""
    where = client.create_experiment(name, artifact_location=(root / name).as_uri())
    common = {"study": study, "sweep_id": "fake"}
    log_run(client, where, root / "files", {**common, "model": "ls", "trained": "False"}, 0)
    return [log_run(client, where, root / "files", {**common, "model": "deeponet", "trained": "True"}, seed,
                    replaced=replaced if seed == 1 else None) for seed in (0, 1)]


def said(stderr: str) -> list[str]:
    """The lines of stderr, but Hydra's own 'Error executing job with overrides: [...]' (it writes it before the
    entry point's line, from its JobReturn)."""
    return [line for line in stderr.strip().splitlines() if not line.startswith("Error executing job")]


def report(uri: str, name: str, out_dir: Path, *overrides: str) -> tuple[int, str, str]:
    """`python -m dvl_deeponet.report` in-process on experiment `name`, without the A-KIT data (its figures skipped):
    (exit code, stdout, stderr)."""
    from dvl_deeponet.report import main

    out, err = io.StringIO(), io.StringIO()
    previous = mlflow.get_tracking_uri()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = call_main(["dvl_deeponet.report", f"tracking_uri={uri}", f"experiment_name={name}",
                          f"out_dir={out_dir}", f"data_root={out_dir.parent / 'no-data'}", "sweep=all",
                          *overrides], main)
    mlflow.set_tracking_uri(previous)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def hostile(tmp_path_factory) -> tuple[Path, str, str]:
    """A report (study=all) of a store whose tags and params are hostile: the display names (NAMES), the sweep id,
    a killed sweep's reason and the epochs param. (out_dir, stdout, stderr)."""
    root = tmp_path_factory.mktemp("hostile")
    uri = f"sqlite:///{root}/mlflow.db"
    client = MlflowClient(uri)
    where = client.create_experiment("hostile", artifact_location=(root / "hostile").as_uri())
    for study in ("noise_resilient", "beyond"):
        common = {"study": study, "sweep_id": SWEEP}
        log_run(client, where, root / "files", {**common, "model": "ls", "trained": "False",
                                                "display": NAMES["ls"]}, 0)
        for seed in (0, 1):
            log_run(client, where, root / "files", {**common, "model": "deeponet", "trained": "True",
                                                    "display": NAMES["deeponet"]}, seed,
                    params={"trainer/max_epochs": EPOCHS})
        parent = client.create_run(where, tags={**common, "role": "sweep", "killed_reason": KILLED})
        client.set_terminated(parent.info.run_id, "KILLED")
    out_dir = root / "reports"
    code, stdout, stderr = report(uri, "hostile", out_dir, "study=all")
    assert code == 0, stderr
    return out_dir, stdout, stderr


def test_hostile_tags_reach_the_latex_escaped(hostile):
    out_dir, _, _ = hostile
    for study in ("noise_resilient", "beyond"):
        tex = (out_dir / study / "table.tex").read_text(encoding="utf-8")
        assert_no_value_commands(tex)
        assert r"\write18" not in tex and "write18" in tex  # the name is there, as text
        assert r"\textbackslash{}immediate\textbackslash{}write18\{touch /tmp/pwned\}" in tex, study
        assert r"\textbackslash{}catcode" in tex  # the epochs param, in the Setup column
    assert r"Mean $R^2$" in (out_dir / "noise_resilient" / "table.tex").read_text(encoding="utf-8")
    assert r"$\pm$" in (out_dir / "noise_resilient" / "table.tex").read_text(encoding="utf-8")


def test_hostile_tags_reach_the_markdown_escaped(hostile):
    out_dir, _, _ = hostile
    headings = {"# DVL-DeepONet report: every study"}
    for path in [out_dir / "README.md", *(out_dir / study / "table.md" for study in ("noise_resilient", "beyond"))]:
        text = path.read_text(encoding="utf-8")
        assert escape.markdown_cell(MIXED) in text and "\\|" in text, path  # the values are there, escaped
        assert not re.search(r"(?<!\\)<", text) and "[link](" not in text and "\x1b" not in text, path
        tables = [block.splitlines() for block in text.split("\n\n") if block.startswith("|")]
        assert tables, path
        for lines in tables:  # each row as many cells as its table's header: no value added a border
            assert {len(markdown_cells(line)) for line in lines} == {len(markdown_cells(lines[0]))}, lines[0]
        for line in text.splitlines():  # every heading is the report's: a study's title, a further table's
            assert not line.startswith("#") or line in headings or line.startswith(("## ", "### ")), line
            assert not line.startswith(("## ", "### ")) or "head" not in line, line
    # The figures were drawn with the names in their legends ($\frac{$ would be a mathtext error).
    assert (out_dir / "beyond" / "fig_beyond.png").stat().st_size > 0
    assert (out_dir / "beyond" / "fig_beyond_pareto.png").stat().st_size > 0


def test_hostile_tags_reach_the_console_without_control_characters(hostile):
    _, stdout, _ = hostile
    assert "\x1b" not in stdout and "\x07" not in stdout
    assert "warning: beyond: runs not in the paper's setup" in stdout and "\\x1b" in stdout


# ---------------------------------------------------------------- malformed artifacts


def csv_bytes(frame: pd.DataFrame, name: str) -> bytes:
    """frame as the file `name` holds it (gzip for .gz)."""
    text = frame.to_csv(index=False).encode()
    return gzip.compress(text) if name.endswith(".gz") else text


def table_cases(name: str, good: bytes) -> dict[str, tuple[bytes, str]]:
    """Malformed versions of a CSV artifact `name` (its good bytes given): case -> (bytes, what the error says)."""
    plain = gzip.decompress(good) if name.endswith(".gz") else good
    frame = pd.read_csv(io.BytesIO(plain))
    text = frame.astype({"v_pred_x": object})
    text.loc[2, "v_pred_x"] = "fast"
    far = frame.copy()
    far.loc[1, "trajectory"] = 99
    infinite = frame.astype({"t": object})
    infinite.loc[0, "t"] = "inf"
    return {
        "missing_column": (csv_bytes(frame.drop(columns=["v_pred_y"]), name), "has no column v_pred_y"),
        "non_numeric": (csv_bytes(text, name), "holds 'fast' in column v_pred_x, row 3 (expected a finite number)"),
        "infinite": (csv_bytes(infinite, name), "holds 'inf' in column t, row 1 (expected a finite number)"),
        "not_a_trajectory": (csv_bytes(far, name), "holds '99' in column trajectory, row 2 (expected an A-KIT "
                                                   "trajectory id"),
        "empty": (b"" if not name.endswith(".gz") else gzip.compress(b""), "is empty"),
        "header_only": (csv_bytes(frame.iloc[:0], name), "has no rows"),
        # Cut after a field that is not a row's last: the row is short, whatever the numbers' lengths.
        "truncated": (good[:len(good) // 2] if name.endswith(".gz") else good[:good.index(b",", len(good) // 2)],
                      "cannot be read as CSV" if name.endswith(".gz") else "has no value in column"),
        "binary": (bytes(range(256)) * 8, "cannot be read as CSV"),
    }


def json_cases() -> dict[str, tuple[bytes, str]]:
    """Malformed versions of test_trajectories.json: case -> (bytes, what the error says)."""
    def table(columns, data) -> bytes:
        return json.dumps({"columns": columns, "data": data}).encode()

    return {
        "empty": (b"", "is not JSON"),
        "truncated": (table(["trajectory", "vrmse"], [[4, 0.1], [5, 0.2]])[:20], "is not JSON"),
        "binary": (bytes(range(256)) * 8, "is not JSON"),
        "a_list": (b"[[4, 0.1]]", "is not a table"),
        "no_data": (b'{"columns": ["trajectory", "vrmse"]}', "is not a table"),
        "ragged_row": (table(["trajectory", "vrmse"], [[4, 0.1], [5]]), "as many values in each row as columns"),
        "no_trajectory": (table(["vrmse"], [[0.1]]), "has no column trajectory"),
        "odd_column": (table(["trajectory", "v/rmse"], [[4, 0.1]]), "has the column 'v/rmse'"),
        "non_numeric": (table(["trajectory", "vrmse"], [[4, "low"]]), "holds 'low' in column vrmse, row 1"),
        "not_a_trajectory": (table(["trajectory", "vrmse"], [[4.5, 0.1]]), "holds '4.5' in column trajectory"),
        "twice": (table(["trajectory", "vrmse"], [[4, 0.1], [4, 0.2]]), "has two rows of trajectory 4"),
    }


def cases() -> list[tuple[str, str, bytes, str]]:
    """(artifact, case, bytes, what the error says) of every artifact kind the report reads."""
    good = artifacts(1)
    found = [(name, case, content, said) for name in ("test_predictions.csv", "val_predictions.csv")
             for case, (content, said) in table_cases(name, good[name]).items()]
    draws_name = "drift_draws.csv.gz"
    draws_cases = table_cases(draws_name, good[draws_name])
    strange = draws(1).astype({"subset": object})
    strange.loc[3, "subset"] = "train"
    draws_cases["subset"] = (csv_bytes(strange, draws_name), "holds 'train' in column subset, row 4 (expected val "
                                                             "or test)")
    draws_cases["not_gzip"] = (good["test_predictions.csv"], "cannot be read as CSV")
    found += [(draws_name, case, content, said) for case, (content, said) in draws_cases.items()]
    found += [("test_trajectories.json", case, content, said) for case, (content, said) in json_cases().items()]
    return found


CASES = cases()


@pytest.fixture(scope="module")
def malformed(tmp_path_factory) -> tuple[str, Path, dict[str, list[str]]]:
    """One store, an experiment per malformed case (its second DeepONet seed's file replaced): (uri, root,
    {experiment: the DeepONet runs' ids})."""
    root = tmp_path_factory.mktemp("malformed")
    uri = f"sqlite:///{root}/mlflow.db"
    client = MlflowClient(uri)
    ids = {f"{name}-{case}": experiment(client, root, f"{name}-{case}", replaced={name: content})
           for name, case, content, _ in CASES}
    ids["good"] = experiment(client, root, "good")
    return uri, root, ids


def test_the_good_store_reports(malformed, tmp_path):
    uri, _, _ = malformed
    code, _, stderr = report(uri, "good", tmp_path / "out", "study=beyond")
    assert code == 0, stderr
    table = pd.read_csv(tmp_path / "out" / "beyond" / "table.csv")
    ensemble = table[table["kind"] == "ensemble"]
    assert len(ensemble) == 1 and ensemble["val_vrmse_mean"].notna().all()  # both members' files read
    assert ensemble["nav_drift_ratio_mean"].notna().all() and table["T4/vrmse_mean"].notna().any()


@pytest.mark.parametrize(("name", "case", "expected"), [(n, c, s) for n, c, _, s in CASES],
                         ids=[f"{n}-{c}" for n, c, _, _ in CASES])
def test_a_malformed_artifact_is_one_error_line(malformed, tmp_path, name, case, expected):
    uri, _, ids = malformed
    code, _, stderr = report(uri, f"{name}-{case}", tmp_path / "out", "study=beyond")
    errors = said(stderr)
    assert code == 2 and len(errors) == 1 and errors[0].startswith("error:") and "Traceback" not in stderr, stderr
    assert errors[0].startswith(f"error: run {ids[f'{name}-{case}'][1]}: its artifact {name} "), errors[0]
    assert expected in errors[0] and "(expected " in errors[0], errors[0]
    assert not (tmp_path / "out" / "beyond" / "table.md").exists()  # no table of half the runs


def test_fig4_reads_the_predictions_checked(tmp_path):
    """Table 4's figure reads each DeepONet-I run's test predictions: a malformed one is the same one line."""
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    ids = experiment(MlflowClient(uri), tmp_path, "fig4", "noise_resilient",
                     {"test_predictions.csv": b"trajectory,t\n4,1.0\n"})
    code, _, stderr = report(uri, "fig4", tmp_path / "out", "study=noise_resilient")
    assert code == 2 and said(stderr) == [
        f"error: run {ids[1]}: its artifact test_predictions.csv has no column v_true_x, v_true_y, v_true_z, "
        "v_pred_x, v_pred_y, v_pred_z (expected a CSV table with the columns trajectory, t, v_true_x, v_true_y, "
        "v_true_z, v_pred_x, v_pred_y, v_pred_z)"], stderr


def test_malformed_params_and_tags_are_one_error_line(tmp_path):
    """The run values the report parses besides artifacts: a LOTO fold's split/test param, the window tag."""
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    client = MlflowClient(uri)
    where = client.create_experiment("values", artifact_location=(tmp_path / "values").as_uri())
    loto = log_run(client, where, tmp_path / "files", {"study": "loto", "model": "ls", "trained": "False",
                                                       "split": "L1"}, 0, params={"split/test": "[1, 'x']"})
    window = log_run(client, where, tmp_path / "files", {"study": "beyond", "model": "ls", "trained": "False",
                                                         "window": "two"}, 0)
    for study, run_id, expected in [
            ("loto", loto, "its param split/test is \"[1, 'x']\" (expected a JSON list of A-KIT trajectory ids"),
            ("beyond", window, "its tag window is 'two' (expected an integer)")]:
        code, _, stderr = report(uri, "values", tmp_path / study, f"study={study}")
        [line] = said(stderr)
        assert code == 2 and line.startswith(f"error: run {run_id}: {expected}"), stderr


def test_tracks_name_the_run_whose_times_its_gt_does_not_cover():
    from dvl_deeponet.report.tracks import check_times

    gt = np.zeros((50, 10))
    gt[:, 0] = np.arange(50.0)  # the GT's times: 0-49 s
    frame = predictions("test", 0).assign(run_id="abc")  # t 100-111 s
    with pytest.raises(DataError, match=r"^run abc: its artifact test_predictions.csv has times 100.000-111.000 s "
                                        r"on trajectory 4, whose GT spans 0.000-49.000 s \(expected"):
        check_times({"net": frame}, {4: gt, 5: gt})
    gt[:, 0] += 95.0  # 95-144 s: covered
    check_times({"net": frame}, {4: gt, 5: gt})


@pytest.mark.slow
def test_the_report_process_exits_2_with_one_line(malformed, tmp_path):
    """As a process: exit status 2, stderr one `error:` line (no traceback), for a binary test_predictions.csv."""
    uri, _, ids = malformed
    done = subprocess.run([sys.executable, "-m", "dvl_deeponet.report", "study=beyond", f"tracking_uri={uri}",
                           "experiment_name=test_predictions.csv-binary", f"out_dir={tmp_path}/out", "sweep=all",
                           f"data_root={tmp_path}/no-data"], capture_output=True, text=True, timeout=300)
    run_id = ids["test_predictions.csv-binary"][1]
    assert done.returncode == 2, done.stderr[-2000:]
    [line] = said(done.stderr)
    assert line.startswith(f"error: run {run_id}: its artifact test_predictions.csv cannot be read as CSV ("), line
