"""A report that no run can break: whatever text a row carries is escaped for each file it lands
in, a bad manifest is a named problem, a path without runs or an output that cannot take a report
is one line, a report that fails leaves the earlier one whole, and the paired section compares runs
one factor apart (linear in the number of runs), every pair only on request."""

from __future__ import annotations

import csv
import io
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from disks import tiny_tmpfs
from report_runs import write_run

from memarena.cards import mikasa, robomme
from memarena.report import leaderboard as lb
from memarena.report import plots
from memarena.report.cost import cost_by_model
from memarena.report.coverage import read_plans
from memarena.report.grid import build_grid
from memarena.report.paired import paired_differences
from memarena.report.published import load_columns, load_published
from memarena.report.render import render_report
from memarena.report.tables import build_tables
from memarena.run.results import load_runs

MEMARENA = [sys.executable, "-m", "memarena"]
# what a --model, a --run-name's id or a registered name may hold: Markdown pipes and line breaks,
# an unbalanced mathtext, HTML, LaTeX commands
HOSTILE = "a|b\nc $\\foo{$ <script>alert(1)</script> \\input{/etc/passwd} 100%_#~^"


def cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([*MEMARENA, *args], capture_output=True, text=True, cwd=cwd, timeout=600)


def one_error(res: subprocess.CompletedProcess, code: int, *expected: str) -> str:
    """The command failed with ``code`` and one error message (no traceback) holding ``expected``."""
    assert res.returncode == code, (res.stdout, res.stderr)
    assert "Traceback" not in res.stderr and res.stderr.strip().startswith("error:"), res.stderr
    assert res.stderr.count("error:") == 1, res.stderr
    squeezed = "".join(res.stderr.split())  # the console folds long lines, wherever they are
    for text in expected:
        assert "".join(text.split()) in squeezed, res.stderr
    return res.stderr


# ----------------------------------------------------------------------------------- escaping

@pytest.fixture(scope="module")
def hostile(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("hostile")
    runs = root / "runs"
    write_run(runs, "hostile", "mikasa", mikasa.CARD, "native", 20, lambda t, i: i % 2 == 0, model=HOSTILE,
              run_id="run|one\nid")
    write_run(runs, "formula", "mikasa", mikasa.CARD, "=cmd|x", 20, lambda t, i: i < 5, model="@sum(A1)")
    write_run(runs, "robomme", "robomme", robomme.CARD, "native", 1, lambda t, i: True, model="$x$ " + HOSTILE)
    result = render_report([runs], root / "report")
    assert result.problems == []
    return root / "report"


def _cells(line: str) -> list[str]:
    """The cells of a GitHub Markdown table line: split at each ``|`` not escaped by a backslash."""
    return re.split(r"(?<!\\)(?:\\\\)*\|", line.strip().strip("|"))


def _tables(text: str) -> list[list[str]]:
    """The Markdown tables of ``text``: each its consecutive lines that start with ``|``."""
    tables, current = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            current.append(line)
        elif current:
            tables.append(current)
            current = []
    return tables


def test_untrusted_text_keeps_every_markdown_table_whole(hostile):
    texts = {p.name: p.read_text() for p in sorted(hostile.rglob("*.md"))}
    for name, text in texts.items():
        for table in _tables(text):
            widths = {len(_cells(line)) for line in table}
            assert len(widths) == 1, (name, table)
        assert "\nc $" not in text and "\nid" not in text, name  # no line break of a name got through
    board = texts["leaderboard.md"]
    assert "a\\|b c $\\\\foo{$ &lt;script&gt;" in board and "run\\|one id" in board
    assert "<script>" not in "".join(texts.values())


def test_untrusted_text_never_starts_a_csv_formula(hostile):
    cells = []
    for name in ("radar.csv", "robomme_categories.csv", "interfaces.csv"):
        cells += [c for row in csv.reader(io.StringIO((hostile / name).read_text())) for c in row]
    assert any("=cmd" in c for c in cells) and any("@sum(A1)" in c for c in cells)  # the runs are in the data
    formulas = [c for c in cells if c[:1] and c[0] in "=+-@" and not re.fullmatch(r"[-+]?[0-9.e+-]+", c)]
    assert formulas == []


def test_untrusted_text_is_escaped_in_latex_and_the_figures_draw_it(hostile):
    tex = (hostile / "tables.tex").read_text()
    assert tex.isascii()
    assert "\\$\\textbackslash{}foo\\{\\$" in tex and "\\textbackslash{}input\\{/etc/passwd\\}" in tex
    assert "\\input{/etc" not in tex and "100\\%\\_\\#\\textasciitilde{}\\textasciicircum{}" in tex
    board = lb.leaderboard(build_tables(load_published(), load_columns(), load_runs([hostile.parent / "runs"]).rows))
    labels = [t.get_text() for t in plots.radar(plots.radar_data(board)).legends[0].get_texts()]
    assert any("\\$\\foo{\\$" in label for label in labels)  # drawn, and $ is a dollar, not mathtext
    for name in ("radar", "robomme_categories"):
        assert (hostile / f"{name}.png").stat().st_size > 10_000


def test_untrusted_text_is_escaped_in_the_page(hostile):
    page = (hostile / "index.html").read_text()
    template = (Path(__file__).resolve().parents[1] / "memarena/report/templates/report.html").read_text()
    assert page.count("<script") == template.count("<script")
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in page


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not installed (scripts/setup.sh installs it)")
def test_latex_with_untrusted_text_compiles(hostile, tmp_path):
    shutil.copy(hostile / "tables.tex", tmp_path)
    res = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "-no-shell-escape", "tables.tex"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stdout[-3000:]


# ----------------------------------------------------------------------------------- grid ids

def test_every_grid_row_has_an_id_of_its_own(tmp_path):
    for model in ("a-b", "a b", "A B"):
        write_run(tmp_path, f"run {model}", "mikasa", mikasa.CARD, "native", 2, lambda t, i: True, model=model)
    loaded = load_runs([tmp_path])
    board = lb.leaderboard(build_tables(load_published(), load_columns(), loaded.rows))
    _, rows = build_grid(board, cost=cost_by_model(loaded.rows))
    ids = [r.id for r in rows]
    assert len(ids) == len(set(ids))
    by = {r.label: r for r in rows}
    assert {"native+reference (a-b)", "native+reference (a b)", "native+reference (A B)"} <= set(by)
    assert by["MemoryVLA"].id != by["MemoryVLA++"].id
    assert by["MemoryVLA"].details["citation"] == "memoryvla" and by["MemoryVLA++"].details["citation"] == "memoryvlapp"
    assert by["native+reference (a b)"].cost.episodes == 10  # each model keeps its own rows


# --------------------------------------------------------------------------------- manifests

BAD_MANIFESTS = {
    "a list": b"[1, 2, 3]", "a number": b"42", "a plan that is text": b'{"planned": "abc"}',
    "a planned key without task": b'{"planned": [{"suite": "mikasa", "episode_index": 0, "seed": 1000}]}',
    "not UTF-8": b'{"run_id": "\xff\xfe"}', "a directory": None,
}


@pytest.mark.parametrize("case", list(BAD_MANIFESTS))
@pytest.mark.parametrize("with_rows", [True, False], ids=["beside rows", "alone"])
def test_a_manifest_that_is_not_a_plan_is_named_as_a_problem(tmp_path, case, with_rows):
    good = write_run(tmp_path, "good", "mikasa", mikasa.CARD, "native", 2, lambda t, i: True)
    bad = write_run(tmp_path, "bad", "mikasa", mikasa.CARD, "retrieval", 2 if with_rows else 0, lambda t, i: True)
    (bad / "manifest.json").unlink()
    if BAD_MANIFESTS[case] is None:
        (bad / "manifest.json").mkdir()
    else:
        (bad / "manifest.json").write_bytes(BAD_MANIFESTS[case])
    loaded = load_runs([tmp_path])
    problems = list(loaded.problems)
    plans = read_plans(loaded.run_dirs, problems)
    named = [p for p in problems if str(bad / "manifest.json") in p]
    if with_rows or case not in ("a plan that is text", "a planned key without task"):
        assert len(named) == 1, problems  # a plan nobody reads (no rows) is not a problem of the report
    assert not any(str(good) in p for p in problems)
    assert len(plans) == 1 and len(loaded.rows) == (20 if with_rows else 10)


def test_the_report_names_a_broken_manifest_beside_rows_and_reports_the_rest(tmp_path):
    write_run(tmp_path / "runs", "good", "mikasa", mikasa.CARD, "native", 2, lambda t, i: True)
    bad = write_run(tmp_path / "runs", "bad", "mikasa", mikasa.CARD, "retrieval", 2, lambda t, i: True)
    (bad / "manifest.json").write_bytes(b"[1, 2, 3]")
    res = cli("report", str(tmp_path / "runs"), "--output", str(tmp_path / "rep"))
    assert res.returncode == 1 and "Traceback" not in res.stderr, res.stderr
    squeezed = "".join(res.stderr.split())  # the console folds long lines, paths included
    assert f"{bad / 'manifest.json'}:notarunmanifest:holdsanarray,notanobject" in squeezed
    summary = (tmp_path / "rep" / "summary.md").read_text()
    assert "| mikasa | native | reference |" in summary and "| mikasa | retrieval | reference |" in summary


# --------------------------------------------------------------------------- paths and output

def test_a_path_that_holds_no_run_says_so_and_writes_nothing(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "notes.txt").write_text("not a run")
    out = tmp_path / "rep"
    one_error(cli("report", str(tmp_path / "empty"), "-o", str(out)), 2, "holds no run directory", "--published-only")
    one_error(cli("report", str(tmp_path / "notes.txt"), "-o", str(out)), 2, "is a file, not a run directory")
    one_error(cli("report", "-o", str(out), cwd=tmp_path), 2, "no runs yet: results/runs does not exist",
              "--published-only")
    (tmp_path / "results" / "runs").mkdir(parents=True)
    one_error(cli("report", "-o", str(out), cwd=tmp_path), 2, "results/runs holds no run directory")
    assert not out.exists()


def test_an_output_that_is_a_file_is_one_line(tmp_path):
    run = write_run(tmp_path / "runs", "r", "mikasa", mikasa.CARD, "native", 1, lambda t, i: True)
    (tmp_path / "taken").write_text("mine")
    one_error(cli("report", str(run), "--output", str(tmp_path / "taken")), 2, "is not a folder")
    one_error(cli("report", str(run), "--output", str(tmp_path / "taken" / "rep")), 2, "is a file")
    assert (tmp_path / "taken").read_text() == "mine"


@pytest.fixture
def tiny_disk(tmp_path):
    with tiny_tmpfs(tmp_path / "disk", "6m") as disk:
        yield disk


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.timeout(300)
def test_a_full_disk_leaves_the_earlier_report_whole_and_is_one_line(tmp_path, tiny_disk):
    runs = tmp_path / "runs"
    write_run(runs, "r", "mikasa", mikasa.CARD, "native", 2, lambda t, i: True)
    out = tiny_disk / "report"
    assert render_report([runs], out).problems == []
    before = _tree(out)
    filler = tiny_disk / "filler"
    # fill the disk, then leave less room than index.html needs; unbuffered, so closing the file has
    # nothing left to write (a buffered one re-raises the full disk at close, by how full it was)
    with open(filler, "wb", buffering=0) as fh:
        try:
            while True:
                fh.write(b"\0" * 2**16)
        except OSError:
            pass
    os.truncate(filler, filler.stat().st_size - 400_000)
    write_run(runs, "r2", "mikasa", mikasa.CARD, "retrieval", 2, lambda t, i: False)  # a report with other numbers
    one_error(cli("report", str(runs), "--output", str(out)), 1, "No space left on device", "unchanged")
    assert _tree(out) == before
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []  # no temporary folder left
    filler.unlink()
    res = cli("report", str(runs), "--output", str(out))
    assert res.returncode == 0, res.stderr
    assert "retrieval" in (out / "summary.md").read_text()


def test_a_read_only_output_is_one_line(tmp_path, tiny_disk):
    run = write_run(tmp_path / "runs", "r", "mikasa", mikasa.CARD, "native", 1, lambda t, i: True)
    subprocess.run(["mount", "-o", "remount,ro", str(tiny_disk)], check=True)
    one_error(cli("report", str(run), "--output", str(tiny_disk / "rep")), 2, "is not writable")
    one_error(cli("report", str(run), "--output", str(tiny_disk)), 2, "is not writable")


# ------------------------------------------------------------------------------------- paired

def _columns(*configs: dict, keys=(("A", 0), ("A", 1), ("B", 0), ("B", 1))) -> pd.DataFrame:
    """Rows of columns on the same episode keys (each dict: policy, and model / intervention where set)."""
    rows = []
    for k, config in enumerate(configs):
        for task, i in keys:
            rows.append({"suite": "mikasa", "actor": "reference", "model": "", "intervention": "none",
                         "checkpoint_sha256": "", **config, "task": task, "category": "c", "episode_index": i,
                         "seed": i, "success": (i + k) % 2 == 0, "status": "ok"})
    return pd.DataFrame(rows)


SEVEN = ({"policy": "native"}, {"policy": "retrieval"}, {"policy": "compression"}, {"policy": "recurrent"},
         {"policy": "current"}, {"policy": "native", "model": "m2"}, {"policy": "native", "intervention": "mask:0-1s"})


def test_the_paired_section_compares_runs_one_factor_apart_against_their_baseline():
    diffs = [d for d in paired_differences(_columns(*SEVEN)) if d.scope == "suite"]
    got = {(d.a, d.b, d.factor) for d in diffs}
    assert got == {("native+reference", f"{p}+reference", "memory interface")
                   for p in ("retrieval", "compression", "recurrent", "current")} | {
        ("native+reference", "native+reference (m2)", "model"),
        ("native+reference", "native+reference [mask:0-1s]", "intervention")}
    every = [d for d in paired_differences(_columns(*SEVEN), pairs="all") if d.scope == "suite"]
    assert len(every) == 21  # 7 runs: every pair on request


def test_one_factor_pairs_grow_linearly_with_the_runs():
    many = [{"policy": p, "model": f"m{k}"} for k in range(30) for p in ("native", "retrieval")]
    diffs = [d for d in paired_differences(_columns(*many)) if d.scope == "suite"]
    # 60 runs: each model's retrieval against its native (30), each policy's models against the first (2 x 29)
    assert len(diffs) == 30 + 2 * 29
    assert len([d for d in paired_differences(_columns(*many), pairs="all") if d.scope == "suite"]) == 60 * 59 // 2


def test_pairs_all_on_the_command_line_and_a_typo_gets_a_suggestion(tmp_path):
    for policy in ("native", "retrieval", "current"):
        write_run(tmp_path / "runs", policy, "mikasa", mikasa.CARD, policy, 2, lambda t, i: i == 0, model=policy)
    one_error(cli("report", str(tmp_path / "runs"), "--pairs", "al", "-o", str(tmp_path / "x")), 2,
              "unknown --pairs value 'al'", "Did you mean 'all'?")
    assert not (tmp_path / "x").exists()
    res = cli("report", str(tmp_path / "runs"), "--pairs", "all", "-o", str(tmp_path / "rep"))
    assert res.returncode == 0, res.stderr
    text = (tmp_path / "rep" / "paired.md").read_text()
    assert text.count("\n## ") == 3 and "Compared: every pair of runs" in text  # three runs, no factor in common
