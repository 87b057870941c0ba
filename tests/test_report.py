"""The report: the paper's tables from published data, reproduced rows in them, leaderboard, paired differences."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pandas as pd
import pytest

from memarena.cards import libero, libero_plus, mikasa, rmbench, robomemarena, robomme
from memarena.episode import EpisodeKey
from memarena.report import layouts
from memarena.report import tables as rt
from memarena.report.comparison import short_task
from memarena.report.paired import newcombe_paired_interval, paired_differences
from memarena.report.published import load_columns, load_published
from memarena.report.render import render_report
from memarena.run.results import EpisodeRow, write_row

TABLES = ("rmbench", "swa-results", "robomme", "robomme-full", "mikasa", "robomemarena", "libero", "liberoplus",
          "liberoplus-breakdown", "liberoplus-noise", "real-world", "real-world-configs")


def line_of(text: str, start: str) -> str:
    """The Markdown table row whose first cell starts with ``start``."""
    return next(line for line in text.splitlines() if line.startswith(f"| {start}"))


def cells_of(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


@pytest.fixture(scope="module")
def published_only(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("published")
    result = render_report([out / "no-runs-here"], out / "reports")
    assert result.problems == []
    return out / "reports"


# ------------------------------------------------------------------------------ published alone

def test_no_local_runs_renders_every_paper_table(published_only):
    for name in TABLES:
        assert (published_only / "tables" / f"{name}.md").read_text().count("\n| ") > 1, name
        assert "\\begin{tabular}" in (published_only / "tables" / f"{name}.tex").read_text(), name
    for name in ("summary.md", "tables.md", "recomputation.md", "leaderboard.md", "leaderboard.json", "index.html",
                 "radar.png", "radar.pdf", "robomme_categories.png", "robomme_categories.pdf"):
        assert (published_only / name).stat().st_size > 0, name
    assert not (published_only / "paired.md").exists()
    assert "No reproduced runs found." in (published_only / "summary.md").read_text()


def test_markdown_cells_match_the_paper(published_only):
    md = (published_only / "tables" / "rmbench.md").read_text()
    assert cells_of(line_of(md, "SimpleMemVLA (Ours)"))[1:] == [
        "**65**", "**100**", "**100**", "**100**", "93", "**91.6**", "**90**", "**100**", "**98**", "**100**", "100",
        "**97.0**", "**94.0**"]
    assert cells_of(line_of(md, "DP [diffusionpolicy]"))[1:] == [
        "1", "0", "0", "11", "20", "6.4", "10", "10", "0", "0", "--", "5.0", "5.8"]
    assert cells_of(line_of(md, "EventVLA"))[-1] == "67.8"  # printed, though its parts give 67.89

    arena = cells_of(line_of((published_only / "tables" / "robomemarena.md").read_text(), "MemER"))
    assert arena[1:] == ["20.0", "36.1", "16.4", "33.2", "27.1", "65.1", "65.0", "79.1", "27.3", "49.1"]
    lib = cells_of(line_of((published_only / "tables" / "libero.md").read_text(), "RIPT-VLA"))
    assert lib[1:] == ["--", "--", "--", "--", "**97.5**"]
    mik = (published_only / "tables" / "mikasa.md").read_text()
    assert cells_of(line_of(mik, "GMP [gmp] (ref.)"))[1:] == ["*98*", "*83*", "*80*", "*61*", "*17*", "*67.8*"]
    assert mik.index("*Compact non-VLA memory policy (reference)*") < mik.index("GMP [gmp]")


def test_latex_cells_match_the_paper(published_only):
    tex = (published_only / "tables" / "rmbench.tex").read_text()
    assert "\\toprule" in tex and "\\bottomrule" in tex and "\\cmidrule(lr){2-7}\\cmidrule(lr){8-13}" in tex
    assert "\\multicolumn{6}{c}{Single-memory M(1)}" in tex
    assert ("SimpleMemVLA (Ours) & \\textbf{65} & \\textbf{100} & \\textbf{100} & \\textbf{100} & 93 & \\textbf{91.6}"
            in tex)
    assert "Obs\\&PU" in tex and "DP~\\citep{diffusionpolicy} & 1 & 0 & 0 & 11" in tex
    mik = (published_only / "tables" / "mikasa.tex").read_text()
    assert "\\rowcolor{gray!15}\nGMP~\\citep{gmp} (ref.) & 98 & 83 & 80 & 61 & 17 & 67.8 \\\\" in mik
    rme = (published_only / "tables" / "robomme.tex").read_text()
    assert "Memory & Method & Integr./VLM & Counting" in rme
    assert "Other & MemER~\\citep{memer} & - & 48.8 & \\underline{53.2} & \\underline{38.0} & 29.5 & 42.4 \\\\" in rme


def test_a_published_row_keeps_its_cells_in_the_files_order_and_a_reported_cells_note():
    """Cells of one row tie on ``order``: a stable sort keeps the file's order on every CPU (an unstable
    one orders ties by the machine's sort kernel), and the row's note is a reported cell's, never the
    "printed as --" note of a missing one."""
    pub, cols = load_published(), load_columns()
    table = rt.build_table("tab:libero", pub, cols)
    ript = next(r for r in table.rows if r.method == "RIPT-VLA")
    in_file = pub[(pub["table"] == "tab:libero") & (pub["method"] == "RIPT-VLA")]["column"].tolist()
    assert list(ript.cells) == in_file
    assert ript.note == "quoted at its reported four-suite average (app:impl)"
    assert any(cell.value is None for cell in ript.cells.values())  # it has cells printed as --


def test_bold_and_underline_of_the_robomme_table_match_the_printed_marks():
    pub, cols = load_published(), load_columns()
    table = rt.build_table("tab:robomme", pub, cols)
    marks = {(r.method, c): cell.emphasis for r in table.rows for c, cell in r.cells.items() if cell.emphasis}
    assert marks == {
        ("SimpleMemVLA", "Counting"): "bold", ("SimpleMemVLA", "Permanence"): "bold",
        ("SimpleMemVLA", "Reference"): "bold", ("SimpleMemVLA", "Imitation"): "bold", ("SimpleMemVLA", "AVG"): "bold",
        ("FrameSamp+Expert", "Counting"): "underline", ("MemER", "Permanence"): "underline",
        ("MemER", "Reference"): "underline", ("FrameSamp+Modul", "Imitation"): "underline",
        ("FrameSamp+Modul", "AVG"): "underline",
    }
    # the reference rows (Human 93 beats nobody in the ranking) and the unranked variants carry no mark
    assert all(not cell.emphasis for r in table.rows if not r.ranked for cell in r.cells.values())


def test_recomputation_lists_every_disagreement_one_line_each(published_only):
    text = (published_only / "recomputation.md").read_text()
    section = text.split("## Disagreements (9)")[1].split("## Not checkable")[0]
    rows = [cells_of(line) for line in section.splitlines()
            if line.startswith("| ") and not line.startswith("| method")]
    got = {(r[0], r[3], r[4], r[5]) for r in rows}
    assert ("EventVLA", "Overall", "67.8", "67.89") in got
    assert ("Fast-WAM", "Total", "51.5", "49.96") in got
    assert ("HiF-VLA", "Average/CSR", "39.8", "40.61") in got
    assert len(rows) == 9 and all(r[8].startswith(("mean(", "weighted_mean(")) for r in rows)


def test_leaderboard_from_published_alone(published_only):
    board = json.loads((published_only / "leaderboard.json").read_text())["suites"]
    assert set(board) == {"rmbench", "robomme", "mikasa", "robomemarena", "libero", "libero-plus"}
    mik = board["mikasa"]["entries"]
    assert [(e["rank"], e["method"]) for e in mik[:3]] == [(1, "SimpleMemVLA"), (2, "MemoryVLA++"), (3, "MemoryVLA")]
    gmp = next(e for e in mik if e["method"] == "GMP")
    assert not gmp["ranked"] and gmp["rank"] is None and gmp["unranked_reason"].startswith("reference")
    assert gmp["citation"] == "gmp"
    lib = [(e["rank"], e["method"]) for e in board["libero"]["entries"][:3]]
    assert lib == [(1, "RIPT-VLA"), (1, "SimpleMemVLA"), (3, "OpenVLA-OFT")]  # ties share a rank


# ---------------------------------------------------------------------------------- mappings

@pytest.mark.parametrize("table, card", [("tab:rmbench", rmbench.CARD), ("tab:robomme-full", robomme.CARD),
                                         ("tab:mikasa", mikasa.CARD)])
def test_every_card_task_maps_onto_a_published_task_column(table, card):
    cols = load_columns()
    task_cols = set(cols.loc[(cols["table"] == table) & (cols["column_kind"] == "task"), "column"])
    mapping = layouts.task_columns()[table]
    assert set(mapping) == {t.name for t in card.tasks}
    assert set(mapping.values()) == task_cols


@pytest.mark.parametrize("table, card", [("tab:robomemarena", robomemarena.CARD), ("tab:libero", libero.CARD),
                                         ("tab:liberoplus", libero_plus.CARD)])
def test_every_card_category_maps_onto_published_category_columns(table, card):
    cols = load_columns()
    cat_cols = set(cols.loc[(cols["table"] == table) & (cols["column_kind"] == "category"), "column"])
    mapping = layouts.category_columns()[table]
    assert set(mapping) == {t.category for t in card.tasks}
    assert {c for v in mapping.values() for c in v} == cat_cols


def test_mikasa_env_ids_map_to_the_paper_columns():
    assert layouts.task_columns()["tab:mikasa"]["RememberColor3-VLA-v0"] == "RC-3"
    assert layouts.task_columns()["tab:mikasa"]["ShellGameTouch-VLA-v0"] == "ShellGame"
    assert layouts.task_columns()["tab:rmbench"]["place_block_mat"] == "Place-Mat"
    assert layouts.category_columns()["tab:libero"]["libero_10"] == ("Long",)


# ------------------------------------------------------------------------------ reproduced rows

MIKASA_SUCCESSES = {"ShellGameTouch-VLA-v0": 7, "InterceptMedium-VLA-v0": 5, "RememberColor3-VLA-v0": 9,
                    "RememberColor5-VLA-v0": 4, "RememberColor9-VLA-v0": 2}  # of 10 each


def _row(run_id, suite, task, category, i, policy, actor, success, on_protocol=True, status="ok", **kw) -> EpisodeRow:
    return EpisodeRow(run_id=run_id, suite=suite, task=task, category=category, episode_index=i, seed=1000 + i,
                      episode_id=EpisodeKey(suite, task, i, 1000 + i).id, policy=policy, actor=actor, success=success, status=status,
                      on_protocol=on_protocol, protocol_hash=f"ph-{suite}-{on_protocol}", git_sha="abc1234def5678",
                      **{"checkpoint_sha256": "", **kw})


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("runs")
    for task in mikasa.CARD.tasks:
        for i in range(10):
            write_row(root / "run-native", _row("run-native", "mikasa", task.name, task.category, i, "native", "tiny",
                                                i < MIKASA_SUCCESSES[task.name]))
            # an off-protocol run that beats everyone: shown, never ranked
            write_row(root / "run-sub", _row("run-sub", "mikasa", task.name, task.category, i, "retrieval", "tiny",
                                             True, on_protocol=False))
        # an infrastructure error never enters a rate
        write_row(root / "run-native", _row("run-native", "mikasa", task.name, task.category, 99, "native", "tiny",
                                            False, status="infra_error"))
    for task in robomme.CARD.tasks:
        for i in range(4):
            write_row(root / "run-rme", _row("run-rme", "robomme", task.name, task.category, i, "native", "tiny",
                                             i < (3 if task.category == "Counting" else 1)))
    result = render_report([root], root / "reports")
    assert result.problems == []
    return root / "reports"


def test_reproduced_rows_land_in_the_mikasa_columns_with_n_and_wilson(reproduced):
    md = (reproduced / "tables" / "mikasa.md").read_text()
    native = cells_of(line_of(md, "†native+tiny"))
    # ShellGame 7/10: Wilson 95% [39.7, 89.2]; RC-3 9/10 is the best ranked value (bold), Avg 27/50 ranks second
    assert native[1] == "70.0 [39.7, 89.2] n=10"
    assert native[3] == "**90.0** [59.6, 98.2] n=10"
    assert native[6] == "<u>54.0</u> [40.4, 67.0] n=50"  # mean of the five tasks, as tab:mikasa's Avg
    assert "<u>44.4</u>" not in md  # MemoryVLA++ drops to rank 3
    simple = cells_of(line_of(md, "SimpleMemVLA (Ours)"))
    assert simple[3] == "<u>71</u>" and simple[6] == "**74.0**"
    assert "run-native" in md and "abc1234def5678" in md and "*Reproduced runs (†)*" in md
    tex = (reproduced / "tables" / "mikasa.tex").read_text()
    assert "\\rowcolor{blue!6}\n$^\\dagger$native+tiny & 70.0{\\tiny\\,[39.7, 89.2], $n$=10}" in tex


def test_off_protocol_rows_are_shown_but_never_ranked(reproduced):
    md = (reproduced / "tables" / "mikasa.md").read_text()
    sub = cells_of(line_of(md, "†retrieval+tiny (unranked: off protocol"))
    assert sub[1:] == ["100.0 [72.2, 100.0] n=10"] * 5 + ["100.0 [92.9, 100.0] n=50"]  # no bold despite 100
    board = json.loads((reproduced / "leaderboard.json").read_text())["suites"]["mikasa"]["entries"]
    by = {e["label"]: e for e in board}
    assert by["native+tiny"]["rank"] == 2 and by["native+tiny"]["source"] == "reproduced"
    assert by["native+tiny"]["n"] == 50 and by["native+tiny"]["run_ids"] == ["run-native"]
    assert by["native+tiny"]["git_shas"] == ["abc1234def5678"]
    off = by["retrieval+tiny"]
    assert not off["ranked"] and off["rank"] is None and off["on_protocol"] is False
    assert "off protocol" in off["unranked_reason"]
    assert "| – | retrieval+tiny † | reproduced | 100.0 [92.9, 100.0] | 50 | off-protocol |" in \
        (reproduced / "leaderboard.md").read_text()


def test_robomme_reproduced_rows_fill_tasks_and_category_averages(reproduced):
    full = cells_of(line_of((reproduced / "tables" / "robomme-full.md").read_text(), "†reproduced"))
    assert full[3] == "75.00 [30.1, 95.4] n=4"  # BinFill 3/4, at the table's two decimals
    assert full[7] == "25.00 [4.6, 69.9] n=4"  # V-Umsk 1/4
    cat = cells_of(line_of((reproduced / "tables" / "robomme.md").read_text(), "†reproduced"))
    assert cat[1] == "native+tiny"
    # Counting = mean of its four tasks (12/16); AVG = mean of the four categories (24/64)
    assert cat[3] == "<u>75.0</u> [50.5, 89.8] n=16"  # second to SimpleMemVLA's 91.5
    assert cat[7] == "37.5 [26.7, 49.7] n=64"


def test_toy_rows_never_appear_in_a_published_table(tmp_path):
    for i in range(3):
        write_row(tmp_path / "toy", _row("toy-run", "toy", "cue", "memory", i, "toy-last", "toy-oracle", True))
    result = render_report([tmp_path], tmp_path / "rep")
    assert result.problems == []
    assert "toy" not in (tmp_path / "rep" / "tables.md").read_text()
    assert "toy" not in (tmp_path / "rep" / "leaderboard.json").read_text()
    assert "| toy | toy-last | toy-oracle |" in (tmp_path / "rep" / "summary.md").read_text()


# ---------------------------------------------------------------------------------- paired

def test_newcombe_interval_matches_the_published_example():
    # Cavo et al. 2012 in Fagerland, Lydersen & Laake ch. 8: estimate -0.0621, 95% CI -0.1186 to -0.0046
    lo, hi = newcombe_paired_interval(59, 6, 16, 80)
    assert (round(lo, 4), round(hi, 4)) == (-0.1186, -0.0046)
    assert newcombe_paired_interval(0, 0, 0, 0) == (-1.0, 1.0)


def _paired_rows(table: list[tuple[str, str, int, bool, bool]]) -> pd.DataFrame:
    rows = []
    for task, cat, i, sa, sb in table:
        for policy, s in (("native", sa), ("retrieval", sb)):
            rows.append({"suite": "mikasa", "policy": policy, "actor": "tiny", "model": "", "intervention": "none",
                         "checkpoint_sha256": "", "task": task, "category": cat, "episode_index": i, "seed": i,
                         "success": s, "status": "ok"})
    return pd.DataFrame(rows)


def test_paired_differences_on_a_hand_computed_example():
    # task A: native wins 3 of 4, retrieval 1 of 4 (discordant 2 / 0); task B: 1 of 2 each, discordant 1 / 1
    table = [("A", "x", 0, True, True), ("A", "x", 1, True, False), ("A", "x", 2, True, False),
             ("A", "x", 3, False, False),
             ("B", "y", 0, True, False), ("B", "y", 1, False, True)]
    rows = _paired_rows(table)
    rows = pd.concat([rows, rows.iloc[[0]].assign(policy="native", episode_index=9)])  # unpaired: ignored
    diffs = {(d.scope, d.name): d for d in paired_differences(rows)}
    suite = diffs[("suite", "all")]
    assert (suite.a, suite.b, suite.n, suite.both, suite.only_a, suite.only_b, suite.neither) == \
        ("native+tiny", "retrieval+tiny", 6, 1, 3, 1, 1)
    assert suite.diff == pytest.approx(2 / 6)
    assert (suite.low, suite.high) == pytest.approx(newcombe_paired_interval(1, 3, 1, 1))
    assert diffs[("task", "A")].diff == pytest.approx(0.5) and diffs[("task", "B")].diff == 0.0
    assert diffs[("category", "x")].n == 4 and diffs[("category", "y")].n == 2


def test_paired_report_is_written_when_pairs_exist(reproduced):
    text = (reproduced / "paired.md").read_text()
    assert "## mikasa: A = native+tiny, B = retrieval+tiny" in text
    # suite: native 27/50, retrieval 50/50 on the same 50 keys (the infra-error episode has no pair)
    suite_line = r"\| suite \| all \| 50 \| 54\.0 \| 100\.0 \| -46\.0 \| \[-[0-9.]+, -[0-9.]+\] \| 0 \| 23 \|"
    assert re.search(suite_line, text)
    assert "| task | RememberColor3-VLA-v0 | 10 | 90.0 | 100.0 | -10.0 |" in text


def _frame(rows: list[EpisodeRow]) -> pd.DataFrame:
    import dataclasses

    return pd.DataFrame([dataclasses.asdict(r) for r in rows])


def test_robomemarena_tsr_csr_and_the_task_weighted_average():
    rows = []
    for task in robomemarena.CARD.tasks:
        for i in range(2):  # Transferring always succeeds; every episode completes 1 of 2 stages
            ok = task.category == "Transferring"
            rows.append(_row("r", "robomemarena", task.name, task.category, i, "native", "tiny", ok,
                             stages_done=2 if ok else 1, stages_total=2))
    est = rt.reproduced_estimates(_frame(rows), "robomemarena", load_columns())
    t = "tab:robomemarena"
    assert est[(t, "Transferring/TSR")].value == 100.0 and est[(t, "Transferring/TSR")].n == 8
    assert est[(t, "Occlusion/TSR")].value == 0.0 and est[(t, "Occlusion/CSR")].value == 50.0
    assert est[(t, "Occlusion/CSR")].n == 44  # stages: 11 tasks x 2 episodes x 2 stages
    # weights 4/11/7/4 from columns.csv: TSR 4/26 of the tasks succeed; CSR (4*100 + 22*50)/26
    assert est[(t, "Average/TSR")].value == pytest.approx(100 * 4 / 26)
    assert est[(t, "Average/CSR")].value == pytest.approx((4 * 100 + 22 * 50) / 26)
    assert est[(t, "Average/TSR")].n == 52


def test_interventions_and_partial_runs_are_unranked_and_incomplete_averages_empty():
    pub, cols = load_published(), load_columns()
    rows = [_row("r", "mikasa", t.name, t.category, i, "native", "tiny", True, intervention="mask:0-1s")
            for t in mikasa.CARD.tasks for i in range(3)]
    rows += [_row("p", "mikasa", "RememberColor3-VLA-v0", "RememberColor", i, "retrieval", "tiny", True)
             for i in range(3)]
    table = rt.build_table("tab:mikasa", pub, cols, _frame(rows))
    by = {r.label: r for r in table.rows if r.reproduced}
    masked = by["native+tiny [mask:0-1s]"]
    assert not masked.ranked and "intervention" in masked.provenance["unranked_reason"]
    assert all(not c.emphasis for c in masked.cells.values())
    partial = by["retrieval+tiny"]
    assert partial.cells["RC-3"].text == "100.0" and partial.cells["Avg"].text == "--"  # Avg needs all five tasks


def test_latex_is_ascii_and_compiles_standalone_with_its_bibliography(reproduced, tmp_path):
    import shutil
    import subprocess

    tex = (reproduced / "tables.tex").read_text()
    assert tex.isascii(), sorted({ch for ch in tex if not ch.isascii()})
    assert tex.count("\\begin{table}") == len(TABLES) and "$^\\dagger$native+tiny" in tex
    assert "\\documentclass" in tex and "\\bibliography{references}" in tex and "\\usepackage{natbib}" not in tex
    if shutil.which("pdflatex") is None:
        pytest.skip("pdflatex not installed (Debian: texlive-latex-base texlive-latex-recommended; "
                    "MEMARENA_TEX=1 bash scripts/install/system.sh)")
    for name in ("tables.tex", "references.bib"):
        shutil.copy(reproduced / name, tmp_path / name)

    def run(*cmd):
        res = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=180)
        assert res.returncode == 0, (cmd, res.stdout[-3000:])
        return res
    run("pdflatex", "-interaction=nonstopmode", "-halt-on-error", "tables.tex")
    if shutil.which("bibtex"):
        bib = run("bibtex", "tables")
        assert "I didn't find a database entry" not in bib.stdout, bib.stdout
        run("pdflatex", "-interaction=nonstopmode", "-halt-on-error", "tables.tex")
        log = run("pdflatex", "-interaction=nonstopmode", "-halt-on-error", "tables.tex").stdout
        assert not re.search(r"Citation .* undefined", log), "a citation prints as [?]"
    assert (tmp_path / "tables.pdf").stat().st_size > 20_000


def test_every_printed_citation_has_a_bibliography_entry(published_only):
    import re

    from memarena.report.latex import citations

    keys = set(re.findall(r"^@\w+\{([^,]+),", (published_only / "references.bib").read_text(), re.M))
    cited = set(citations(rt.build_tables(load_published(), load_columns())))
    assert cited and cited <= keys, sorted(cited - keys)
    assert set(re.findall(r"\\citep\{([^}]+)\}", (published_only / "tables.tex").read_text())) <= keys


def test_a_long_reproduced_label_is_cut_in_latex_and_given_in_full_in_a_note(reproduced):
    tex = (reproduced / "tables" / "mikasa.tex").read_text()
    # the off-protocol run: label and reason move to a note under the table, the row stays narrow
    row = next(line for line in tex.splitlines() if line.startswith("$^\\dagger$retrieval+tiny"))
    assert row.startswith("$^\\dagger$retrieval+tiny$^{\\mathrm{a}}$ & ") and "unranked" not in row
    note = tex[tex.index("\\parbox"):]
    assert "$^{\\mathrm{a}}$\\,retrieval+tiny; unranked: off protocol (a subset of the suite's episodes)." in note
    assert "run-native" in note and "infrastructure errors excluded" in note


def test_a_label_longer_than_the_limit_is_cut_with_an_ellipsis():
    from memarena.report.latex import LABEL_MAX, table_latex

    rows = [_row("r", "mikasa", t.name, t.category, i, "native", "tiny", True, model="a-very-long-served-model")
            for t in mikasa.CARD.tasks for i in range(2)]
    tex = table_latex(rt.build_table("tab:mikasa", load_published(), load_columns(), _frame(rows)))
    row = next(line for line in tex.splitlines() if line.startswith("$^\\dagger$native"))
    label = row.split(" & ")[0]
    assert label == "$^\\dagger$native+tiny (a-very-l\\ldots{}$^{\\mathrm{a}}$"
    assert len("native+tiny (a-very-l") == LABEL_MAX - 1
    assert "$^{\\mathrm{a}}$\\,native+tiny (a-very-long-served-model)" in tex


def test_report_carries_the_controlled_comparison_with_n_and_intervals(tmp_path):
    from memarena.report.render import render_report

    render_report([tmp_path / "no-runs"], tmp_path / "rep")
    text = (tmp_path / "rep" / "comparison.md").read_text()
    short, long_ = text.split("## MIKASA-Robo long-horizon tasks (`mikasa-long`)")
    for interface in ("oracle", "native", "retrieval", "compression", "recurrent", "symbolic-gt", "current"):
        assert f"| {interface} |" in short
    assert "(n=10)" in short and "[72, 100]" in short  # Wilson 95% of 10/10
    # the long-horizon comparison is its own table, n = 20 per cell, with its mechanism tables under it
    assert "RememberColor3-Long" in long_ and "RememberColor3-Long" not in short
    for interface in ("ceiling", "native", "retrieval", "compression", "recurrent", "symbolic-gt", "current"):
        assert f"| {interface} |" in long_
    assert "(n=20)" in long_ and "(n=10)" not in long_
    assert "#### Retrieval's uniform picks and the cue" in long_ and "#### Probe accuracy by time since the cue ended" in long_
    assert (tmp_path / "rep" / "interfaces_long.png").stat().st_size > 0


def _comparison_rows(cells: dict[tuple[str, str], tuple[int, int]]) -> pd.DataFrame:
    """Run rows giving each (label, task) ``k`` successes of ``n`` (ceiling: reference, no checkpoint)."""
    rows = []
    for (label, task), (k, n) in cells.items():
        for i in range(n):
            rows.append({"task": task, "policy": "native" if label == "ceiling" else label, "actor": "reference",
                         "checkpoint_sha256": "" if label == "ceiling" else "abc", "intervention": "none",
                         "status": "ok", "success": i < k})
    return pd.DataFrame(rows)


def test_a_task_counts_only_where_the_floor_is_near_chance_and_the_ceiling_above_it():
    from memarena.report import comparison

    rows = _comparison_rows({("ceiling", "A"): (10, 10), ("current", "A"): (3, 10), ("native", "A"): (8, 10),
                             ("ceiling", "B"): (20, 20), ("current", "B"): (12, 20), ("native", "B"): (20, 20),
                             ("ceiling", "C"): (5, 10), ("current", "C"): (4, 10), ("native", "C"): (5, 10)})
    probe = pd.DataFrame({"memory": ["native"] * 3, "task": ["A", "B", "C"], "intervention": ["none"] * 3,
                          "accuracy": [0.9, 1.0, 0.0], "chance": [1 / 3, 1 / 3, 0.0], "n_episodes": [6] * 3,
                          "rmse": [float("nan"), float("nan"), 0.1]})
    checks = comparison.task_checks(comparison.comparison_table(rows, probe)).set_index("task")
    assert checks["counts"].to_dict() == {"A": True, "B": False, "C": False}
    assert not checks.loc["B", "needed"] and checks.loc["B", "feasible"]  # floor 60 [39, 78] lies above 33, under 100 [84, 100]
    assert checks.loc["C", "needed"] and not checks.loc["C", "feasible"]  # continuous: no chance check; 5/10 vs 4/10
    assert "lies above chance" in checks.loc["B", "why"] and "not above the floor" in checks.loc["C", "why"]
    score = comparison.memory_score(comparison.comparison_table(rows, probe), checks.reset_index()).set_index("interface")
    assert score.loc["native", ["successes", "n"]].tolist() == [8, 10]  # task A alone


def test_where_the_rows_record_answers_a_task_is_scored_on_first_answers_so_retries_do_not_count():
    """A floor that succeeds by trying cubes in turn: 16/20 successes, 5 of them on its first answer.
    Scored on success the task would not count (floor far above chance); on first answers it does,
    and the memory score pools first-answer successes."""
    from memarena.report import comparison

    rows = _comparison_rows({("ceiling", "L"): (20, 20), ("current", "L"): (16, 20), ("native", "L"): (18, 20)})
    changes = {"ceiling": [0] * 20, "current": [0] * 5 + [1] * 11 + [2] * 4, "native": [0] * 17 + [1] * 3}
    rows["answer_changes"] = [c for label in ("ceiling", "current", "native") for c in changes[label]]
    probe = pd.DataFrame({"memory": ["native"], "task": ["L"], "intervention": ["none"], "accuracy": [1.0],
                          "chance": [1 / 3], "n_episodes": [6], "rmse": [float("nan")]})
    table = comparison.comparison_table(rows, probe)
    cell = table[(table["interface"] == "native") & (table["task"] == "L")].iloc[0]
    assert (cell["successes"], cell["first_successes"]) == (18, 17)  # success on its first answer: 17 of 18
    checks = comparison.task_checks(table).set_index("task")
    assert checks.loc["L", "score"] == "first answer" and checks.loc["L", "counts"]
    assert checks.loc["L", "floor"] == "25 [11, 47] (n=20)"  # 5/20, not 16/20
    score = comparison.memory_score(table, checks.reset_index()).set_index("interface")
    assert score.loc["native", ["successes", "n"]].tolist() == [17, 20]
    assert score.loc["current", ["successes", "n"]].tolist() == [5, 20]
    # without the answers (rows from before they were recorded) the same task is scored on success
    plain = comparison.task_checks(comparison.comparison_table(rows.drop(columns="answer_changes"), probe)).set_index("task")
    assert plain.loc["L", "score"] == "success" and not plain.loc["L", "counts"]


def test_a_report_of_local_comparison_runs_scores_them_on_the_answers_their_rows_record(tmp_path):
    """Rows as the runner writes them carry the actor's answers in ``info``: the report's own
    reproduced comparison reads them from there, so a floor that retries is scored on its first
    answers, as the stored comparisons are."""
    task = "RememberColor3-VLA-v0"
    category = next(t.category for t in mikasa.CARD.tasks if t.name == task)
    changes = {"ceiling": [0] * 20, "current": [0] * 4 + [1] * 16, "native": [0] * 19 + [1]}
    for label, per in changes.items():
        for i, c in enumerate(per):
            write_row(tmp_path / f"run-{label}", _row(
                f"run-{label}", "mikasa", task, category, i, "current" if label == "ceiling" else label, "reference",
                True, checkpoint_sha256="" if label == "ceiling" else "abc",
                info=json.dumps({"actor": {"answer_reads": 9, "answer_changes": c}})))
    result = render_report([tmp_path], tmp_path / "reports")
    assert result.problems == []
    md = (tmp_path / "reports" / "comparison.md").read_text()
    local = md.split("### Reproduced runs in this report")[1].split("### Stored runs")[0]
    assert "| interface | RememberColor3 | mean |" in local  # the stored probe's other tasks were not run here
    assert "#### Which tasks count (reproduced runs)" in local
    assert "| RememberColor3 | first answer | 33 | 20 [8, 42] (n=20) | 100 [84, 100] (n=20) | yes |" in local
    assert "| native | 95 [76, 99] (n=20) | – |" in local  # 19 of 20 on the first answer; no probe of its reader


def test_a_task_only_the_ceiling_ran_is_shown_apart_and_stays_out_of_the_interfaces_means(tmp_path):
    """A task no reader was trained on has only the true-latent ceiling's rows: it gets its own table
    (the executor alone), and the comparison's means and memory score pool the read tasks only, so the
    ceiling's mean is over the same tasks as every reader's."""
    from memarena.report import comparison

    read, unread = "RememberColor3-VLA-v0", "RememberColor5-VLA-v0"
    category = next(t.category for t in mikasa.CARD.tasks if t.name == read)
    cells = {("ceiling", read): 20, ("current", read): 4, ("native", read): 19, ("ceiling", unread): 10}
    for (label, task), k in cells.items():
        for i in range(20):
            write_row(tmp_path / f"run-{label}", _row(
                f"run-{label}", "mikasa", task, category, i, "current" if label == "ceiling" else label, "reference",
                i < k, checkpoint_sha256="" if label == "ceiling" else "abc",
                info=json.dumps({"actor": {"answer_reads": 9, "answer_changes": 0}})))
    result = render_report([tmp_path], tmp_path / "reports")
    assert result.problems == []
    local = (tmp_path / "reports" / "comparison.md").read_text().split("### Reproduced runs in this report")[1]
    local = local.split("### Stored runs")[0]
    table, apart = local.split("#### Tasks without a reader yet: the executor alone")
    assert "| interface | RememberColor3 | mean |" in table and "RememberColor5" not in table
    assert line_of(table, "ceiling").count("100 [84, 100] (n=20)") == 2  # RememberColor3 and its mean: 20 of 20
    assert "| interface | RememberColor5 | mean |" in apart and "50 [30, 70] (n=20)" in apart
    assert "No reader was trained on RememberColor5" in apart
    from memarena.run.results import load_runs

    rows, rest = comparison.reader_split(load_runs([tmp_path]).rows)
    assert set(rows["task"]) == {read} and set(rest["task"]) == {unread} and len(rest) == 20


def test_reproduced_comparison_runs_show_the_probe_of_the_reader_they_used_only(tmp_path):
    """The stored probe measured the shipped readers: a local run of the shipped native reader shows
    its probe accuracy, a run of another checkpoint shows none."""
    from memarena.report import comparison

    rows, probe = comparison.load_stored(comparison.COMPARISON_DIR)
    native = rows[(rows["policy"] == "native") & (rows["task"] == "RememberColor3-VLA-v0")]
    mine = comparison.probe_of(native, probe)
    assert set(zip(mine["memory"], mine["task"])) == {("native", "RememberColor3-VLA-v0")}
    assert mine["accuracy"].notna().all()
    other = comparison.probe_of(native.assign(checkpoint_sha256="f" * 64), probe)
    assert len(other) == len(mine) and other["accuracy"].isna().all()
    assert other["chance"].tolist() == mine["chance"].tolist()  # the task's chance rate stays


def test_the_stored_long_comparison_counts_rememberColor3_long_on_first_answers():
    """On RememberColor3-Long the floor's successes are mostly retries (a wrong touch does not end the
    episode): scored on first answers it is near chance, so the task counts and gets a memory score."""
    from memarena.report import comparison

    rows, probe = comparison.load_stored(comparison.COMPARISON_LONG_DIR)
    assert rows["answer_changes"].notna().all()  # every reader's rows record their answers
    table = comparison.comparison_table(rows, probe)
    per = table[table["task"] == "RememberColor3-Long"].set_index("interface")
    assert (per["first_successes"] <= per["successes"]).all()
    assert per.loc["ceiling", "first_successes"] == per.loc["ceiling", "successes"]  # the true latent never changes
    assert per.loc["current", "first_successes"] < per.loc["current", "successes"]
    checks = comparison.task_checks(table).set_index("task")
    assert checks.loc["RememberColor3-Long", "score"] == "first answer" and checks.loc["RememberColor3-Long", "counts"]
    assert ("Memory score (first-answer success pooled over BunchOfColors3-Long, BunchOfColors5-Long, RememberColor3-Long, "
            "RememberColor5-Long, RememberColor9-Long, SeqOfColors3-Long, SeqOfColors5-Long)" in comparison.checks_markdown(table))


def test_the_stored_long_comparison_has_seqofcolors3_long_rows_the_ceiling_solves_and_only_the_store_reads():
    """SeqOfColors3-Long meets the counting rule (floor at chance, ceiling above it). symbolic-gt, whose
    store holds the order as class ids, succeeds in some episodes; the pixel readers trained on the
    same 210 episodes of seven tasks read no order (docs/reference.md)."""
    from memarena.report import comparison

    table = comparison.comparison_table(*comparison.load_stored(comparison.COMPARISON_LONG_DIR))
    per = table[table["task"] == "SeqOfColors3-Long"].set_index("interface")
    assert (per["n"] == 20).all() and per.loc["ceiling", "first_successes"] == 20
    readers = per.drop(index="ceiling")
    assert set(readers.index) == {"native", "retrieval", "compression", "recurrent", "symbolic-gt", "current"}
    assert per.loc["symbolic-gt", "first_successes"] > per.loc["current", "first_successes"] == 0
    assert (readers.drop(index="symbolic-gt")["probe_accuracy"] == 0).all()
    assert comparison.task_checks(table).set_index("task").loc["SeqOfColors3-Long", "counts"]


LONG_TASKS = tuple(short_task(t.name) for t in mikasa.LONG_CARD.tasks)  # the card's seven


def test_the_stored_long_comparison_runs_every_interface_on_every_card_task_and_every_task_counts(tmp_path):
    """Every row (the ceiling, five pixel interfaces, the store, the floor) ran all seven mikasa-long card
    tasks, n = 20 each; no task is left without a reader, every one counts, and the report shows one
    table whose memory score pools all seven."""
    from memarena.report import comparison
    from memarena.report.render import render_report

    rows, probe = comparison.load_stored(comparison.COMPARISON_LONG_DIR)
    read, unread = comparison.reader_split(rows)
    assert unread.empty and (read["status"] == "ok").all()
    labels = read.assign(interface=read.apply(comparison.label, axis=1))
    sizes = labels.groupby(["interface", "task"]).size()
    assert set(sizes.index.get_level_values("interface")) == {"ceiling", "native", "retrieval", "compression",
                                                              "recurrent", "symbolic-gt", "current"}
    assert {comparison.short_task(t) for t in sizes.index.get_level_values("task")} == set(LONG_TASKS)
    assert len(sizes) == 49 and (sizes == 20).all()
    checks = comparison.task_checks(comparison.comparison_table(rows, probe))
    assert set(checks["task"]) == set(LONG_TASKS) and checks["counts"].all()
    render_report([tmp_path / "no-runs"], tmp_path / "rep")
    text = (tmp_path / "rep" / "comparison.md").read_text()
    long_ = text.split("## MIKASA-Robo long-horizon tasks (`mikasa-long`)")[1]
    assert "Tasks without a reader yet" not in long_
    assert "pooled over BunchOfColors3-Long, BunchOfColors5-Long, RememberColor3-Long" in long_


def test_on_the_stored_long_comparison_the_sets_of_colours_separate_native_and_retrieval_from_compression():
    """BunchOfColors3/5-Long (a set of colours shown at once): native and retrieval succeed on most
    first answers, compression's 64 tokens on almost none, the Wilson intervals apart; the recurrent
    state is inside the floor's interval on every task (docs/reference.md)."""
    from memarena.report import comparison

    table = comparison.comparison_table(*comparison.load_stored(comparison.COMPARISON_LONG_DIR)).set_index(["interface", "task"])
    for task in ("BunchOfColors3-Long", "BunchOfColors5-Long"):
        for reader in ("native", "retrieval"):
            assert table.loc[(reader, task), "first_ci_low"] > table.loc[("compression", task), "first_ci_high"]
    for task in LONG_TASKS:
        floor = table.loc[("current", task)]
        assert floor["first_ci_low"] <= table.loc[("recurrent", task), "first_success"] <= floor["first_ci_high"]


def test_the_stored_short_comparison_scores_remembercolor_on_first_answers_and_leaves_intercept_out():
    """RememberColor's rows record the actor's answers; InterceptMedium's continuous latent has none to
    count, so it stays on success, and its ceiling is not above its floor."""
    from memarena.report import comparison

    table = comparison.comparison_table(*comparison.load_stored(comparison.COMPARISON_DIR))
    checks = comparison.task_checks(table).set_index("task")
    assert checks["counts"].to_dict() == {"InterceptMedium": False, "RememberColor3": True,
                                          "RememberColor5": True, "RememberColor9": True}
    assert checks["score"].to_dict() == {"InterceptMedium": "success", "RememberColor3": "first answer",
                                         "RememberColor5": "first answer", "RememberColor9": "first answer"}
    per = table[table["task"] == "RememberColor3"].set_index("interface")
    assert per.loc["current", "first_successes"] < per.loc["current", "successes"]  # the floor's retries
    text = comparison.checks_markdown(table)
    assert "Memory score (first-answer success pooled over RememberColor3, RememberColor5, RememberColor9)" in text
    score = comparison.memory_score(table, checks.reset_index()).set_index("interface")
    assert "oracle" not in score.index  # it records no answers, so it has no first-answer score
    assert score.loc["current", ["successes", "n"]].tolist() == [3, 30]


def test_the_docs_long_comparison_tables_are_the_stored_rows():
    """docs/reference.md's tables of the long-horizon comparison (first answers; closed-loop success /
    probe accuracy) are what the stored rows and probes give, cell for cell, and its tasks-that-count,
    memory-score and intervention tables are the report's, verbatim."""
    from memarena.report import comparison

    stored = comparison.comparison_table(*comparison.load_stored(comparison.COMPARISON_LONG_DIR))
    table = stored.set_index(["interface", "task"])
    doc = (Path(__file__).resolve().parents[1] / "docs" / "reference.md").read_text()
    section = doc.split("### The long-horizon comparison on all seven card tasks")[1].split("\n### ")[0]
    pct = comparison._pct  # the report's percentage ("–" where there is none)
    for iface in ("ceiling", "native", "retrieval", "compression", "recurrent", "symbolic-gt", "current"):
        cells = [table.loc[(iface, t)] for t in LONG_TASKS]
        first = [f"{pct(r['first_success'])} [{pct(r['first_ci_low'])}, {pct(r['first_ci_high'])}]" for r in cells]
        assert f"| {iface} | " + " | ".join(first) + " |" in section, iface
        probed = [f"{pct(r['success'])} / {pct(r['probe_accuracy'])}" for r in cells]
        assert f"| {iface} | " + " | ".join(probed) + " |" in section, iface
    assert comparison.checks_markdown(stored) in section
    assert comparison.interventions_markdown(stored) in section
