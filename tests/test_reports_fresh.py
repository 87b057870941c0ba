"""The repository's ``reports/`` reads without running anything, and is never stale: it is what
``memarena report --published-only --output reports`` renders from ``results/published``, the
submitted bundles of ``results/submissions`` and the stored comparison today."""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from memarena.report.freshness import REGENERATE, stale_files

REPO = Path(__file__).resolve().parents[1]
COMMITTED = REPO / "reports"
#: The stored example and any other bundle committed to the board (scripts/stored-submission.sh makes the example).
STORED = sorted(p for p in (REPO / "results" / "submissions").glob("*") if (p / "bundle.json").is_file())


@pytest.fixture(scope="module")
def fresh(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("fresh") / "reports"
    cmd = REGENERATE.split()[1:-1] + [str(out)]  # the documented command, into a temporary folder
    res = subprocess.run([sys.executable, "-m", "memarena", *cmd], cwd=REPO, capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "wrote " in res.stdout and "index.html" in res.stdout
    return out


def test_the_committed_report_is_what_the_data_renders_today(fresh):
    assert COMMITTED.is_dir(), f"reports/ is missing: run `{REGENERATE}`"
    stale = stale_files(COMMITTED, fresh)
    assert stale == [], f"reports/ is stale ({'; '.join(stale)}): run `{REGENERATE}` and commit it"


def test_the_committed_report_holds_the_page_the_tables_and_the_figures():
    for name in ("index.html", "leaderboard.md", "leaderboard.json", "tables.md", "tables.tex", "references.bib",
                 "comparison.md", "recomputation.md", "tables/mikasa.tex", "tables/mikasa.md"):
        assert (COMMITTED / name).stat().st_size > 0, name
    for figure in ("radar", "interfaces", "interfaces_long", "interfaces_late", "robomme_categories"):
        for ext in ("png", "pdf", "csv"):
            assert (COMMITTED / f"{figure}.{ext}").stat().st_size > 0, f"{figure}.{ext}"
    assert "No reproduced runs found." in (COMMITTED / "summary.md").read_text()  # published data alone


def test_a_changed_number_or_figure_makes_the_report_stale(fresh, tmp_path):
    copy = tmp_path / "reports"
    shutil.copytree(fresh, copy)
    assert stale_files(copy, fresh) == []
    board = copy / "leaderboard.md"
    board.write_text(board.read_text().replace("| 74.0 |", "| 74.1 |", 1))
    shutil.copy(fresh / "interfaces.png", copy / "radar.png")  # a figure of other data
    (copy / "tables" / "mikasa.tex").unlink()
    assert stale_files(copy, fresh) == ["tables/mikasa.tex: missing", "leaderboard.md: differs", "radar.png: differs"]


def test_published_only_reads_no_run_directory(tmp_path):
    res = subprocess.run([sys.executable, "-m", "memarena", "report", "results/runs", "--published-only", "-o",
                          str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "--published-only reads no run directory" in res.stdout + res.stderr


@pytest.mark.parametrize("stored", STORED, ids=[p.name for p in STORED])
def test_the_committed_report_shows_each_stored_submission_with_its_state_and_coverage_bar(stored):
    name = html.escape(json.loads((stored / "bundle.json").read_text())["name"])
    page = (COMMITTED / "index.html").read_text()
    grid = page[page.index('<table id="grid"'):page.index("</table>", page.index('<table id="grid"'))]
    rows = [r for r in re.findall(r'<tr id="s-[^"]*"[^>]*>.*?</tr>', grid, re.S) if f"<span>{name}" in r.replace("<wbr>", "")]
    assert len(rows) == 1, f"{stored.name} is not in the committed grid: run `{REGENERATE}`"
    assert 'data-source="submitted"' in rows[0] and 'class="bar"' in rows[0] and " counted" in rows[0]
    assert re.search(r"verified with re-run \d+ of \d+", rows[0]), "the stored example is shown verified with its re-run"
    assert f"| {name} ‡ | submitted |" in (COMMITTED / "leaderboard.md").read_text()
