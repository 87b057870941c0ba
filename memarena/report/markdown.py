"""The report's Markdown: paper tables, recomputed averages, emphasis, run summary, comparison.

Pure functions of the report's data; :mod:`memarena.report.render` writes them.
"""

from __future__ import annotations

import pandas as pd

from memarena.report import budget, comparison
from memarena.report.escape import md_escape
from memarena.report.labels import LEGEND, label_cells, label_headers, provenance_notes, row_groups
from memarena.report.summary import summarize, to_markdown
from memarena.report.tables import Cell, Table

__all__ = ["table_markdown", "recomputation_markdown", "emphasis_markdown", "summary_markdown", "comparison_markdown"]


def _md_value(cell: Cell, reference: bool) -> str:
    text = cell.text
    if cell.emphasis == "bold":
        text = f"**{text}**"
    elif cell.emphasis == "underline":
        text = f"<u>{text}</u>"
    if reference and cell.text != "--":
        text = f"*{text}*"
    if cell.estimate is not None:
        e = cell.estimate
        text += f" [{e.low:.1f}, {e.high:.1f}] n={e.n}"
    return text


def table_markdown(table: Table) -> str:
    """One table in the paper's layout as GitHub Markdown."""
    heads = label_headers(table) + [md_escape(c.column) for c in table.columns]
    lines = [f"### {table.title} (`{table.table}`)\n\n", "| " + " | ".join(heads) + " |\n",
             "|" + "---|" * len(label_headers(table)) + "---:|" * len(table.columns) + "\n"]
    blank = [""] * (len(heads) - 1)
    for group, rows in row_groups(table.rows):
        if group and not table.memory_layout:
            lines.append("| " + " | ".join([f"*{md_escape(group)}*", *blank]) + " |\n")
        for r in rows:
            cells = [_md_value(r.cells[c.column], r.kind == "reference") if c.column in r.cells else ""
                     for c in table.columns]
            lines.append("| " + " | ".join([md_escape(c) for c in label_cells(table, r)] + cells) + " |\n")
    lines.append(f"\n{LEGEND}\n")
    lines.extend(f"\n{md_escape(n)}\n" for n in provenance_notes(table))
    return "".join(lines)


def recomputation_markdown(checks: list) -> str:
    """``reports/recomputation.md``: every disagreement, one line each, nothing hidden or fixed."""
    dis = [c for c in checks if c.status == "disagree"]
    unv = [c for c in checks if c.status == "unverifiable"]
    agree = sum(c.status == "agree" for c in checks)
    lines = ["# Recomputed averages\n\n",
             f"Every printed aggregate of `results/published` recomputed from its printed parts by "
             f"`memarena.report.published.audit_averages`: {agree} agree, {len(dis)} disagree, {len(unv)} cannot be "
             "checked. The printed values stay as published in every table; a disagreement is reported, not fixed. "
             "Tolerance: half a unit of the printed last digit plus the propagated rounding of the parts.\n\n",
             f"## Disagreements ({len(dis)})\n\n",
             "| method | suite | table | column | printed | recomputed | difference | tolerance | rule | detail |\n",
             "|---|---|---|---|---:|---:|---:|---:|---|---|\n"]
    for c in dis:
        lines.append(f"| {c.method} | {c.suite} | `{c.table}` | {c.column} | {c.printed:g} | {c.recomputed:.2f} | "
                     f"{c.printed - c.recomputed:+.2f} | {c.tolerance:.3f} | {c.rule.replace('|', '/')} | "
                     f"{c.detail.replace('|', '/')} |\n")
    lines += [f"\n## Not checkable ({len(unv)})\n\n", "| method | table | column | printed | why |\n",
              "|---|---|---|---:|---|\n"]
    lines += [f"| {c.method} | `{c.table}` | {c.column} | {c.printed:g} | {c.detail} |\n" for c in unv]
    return "".join(lines)


def emphasis_markdown(tables: list[Table]) -> str:
    """Cells whose recomputed emphasis differs from the emphasis printed in the paper."""
    lines = ["\n## Emphasis recomputed vs printed\n\n",
             "The tables mark rank 1 bold and rank 2 underlined among ranked rows. Where the paper prints "
             "otherwise (it underlines only in the RoboMME tables, bolds a reference row in MIKASA, and bolds "
             "single-row tables) the difference is listed here.\n\n",
             "| table | method | column | value | printed | recomputed |\n", "|---|---|---|---:|---|---|\n"]
    for t in tables:
        for r in t.rows:
            for col, cell in r.cells.items():
                if not r.reproduced and cell.emphasis != cell.printed_emphasis:
                    lines.append(f"| `{t.table}` | {r.method} | {col} | {cell.text} | {cell.printed_emphasis or '-'} | "
                                 f"{cell.emphasis or '-'} |\n")
    return "".join(lines)


def summary_markdown(rows: pd.DataFrame) -> str:
    """``summary.md``: reproduced runs by suite, category and task, with Wilson 95% and coverage."""
    parts = ["# Reproduced runs\n"]
    if rows.empty:
        parts.append("No reproduced runs found.\n")
    for by in ("suite", "category", "task"):
        parts.append(f"\n## Success by {by}\n\n")
        parts.append(to_markdown(summarize(rows, by), by))
    return "".join(parts)


def frame_markdown(df: pd.DataFrame) -> str:
    """A plain Markdown table of ``df`` (floats to two decimals; below 0.1, two significant digits)."""
    def cell(v) -> str:
        if not isinstance(v, float):
            return str(v)
        return f"{v:.2g}" if 0 < abs(v) < 0.1 else f"{v:.2f}"

    lines = ["| " + " | ".join(map(str, df.columns)) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


def _table_section(heading: str, rows: pd.DataFrame, probe: pd.DataFrame | None, checks_heading: str,
                   interventions: bool = False) -> list[str]:
    """The comparison of the run ``rows`` under ``heading``: the table of the tasks some reader ran on,
    the tasks that count and the memory score over them (and the probes under interventions), then
    the true-latent ceiling alone on the tasks no reader ran on
    (:func:`memarena.report.comparison.reader_split`)."""
    read, unread = comparison.reader_split(rows)
    out = [f"\n### {heading}\n"]
    if not read.empty:
        table = comparison.comparison_table(read, probe)
        out.append("\n" + comparison.to_markdown(table) + "\n")
        checks = comparison.checks_markdown(table)
        if checks:
            out.append(f"\n#### {checks_heading}\n\n" + checks + "\n")
        masked = comparison.interventions_markdown(table) if interventions else ""
        if masked:
            out.append("\n#### Probes under history interventions\n\n" + masked + "\n")
    if not unread.empty:
        out.append("\n#### Tasks without a reader yet: the executor alone\n\n" + comparison.readerless_markdown(unread))
    return out


def comparison_markdown(rows: pd.DataFrame) -> str:
    """The controlled comparisons of interfaces on MIKASA, one section per suite
    (:data:`memarena.report.comparison.STORED`): from local reference-reader runs of that suite when
    there are any, and from its stored measured runs (with their run ids and mechanism tables)."""
    parts = ["# Controlled comparison of memory interfaces (MIKASA-Robo, reference reader)\n"]
    for suite, (title, store, _, _) in comparison.STORED.items():
        local = rows[(rows["suite"] == suite) & rows["actor"].isin(["reference", "oracle"])] if not rows.empty else rows
        stored, probe = comparison.load_stored(store) if (store / "runs.csv").exists() else (None, None)
        section = []
        if not local.empty:
            section += _table_section("Reproduced runs in this report", local,
                                      None if probe is None else comparison.probe_of(local, probe),
                                      "Which tasks count (reproduced runs)")
        if stored is not None:
            runs = ", ".join(sorted(stored["run_id"].unique()))
            section += _table_section(f"Stored runs (`results/{store.name}/`, runs {runs})", stored, probe,
                                      "Which tasks count", interventions=True)
            for name, heading in comparison.MECHANISMS.items():
                if (store / name).exists():
                    section.append(f"\n#### {heading} (`results/{store.name}/{name}`)\n\n"
                                   + frame_markdown(pd.read_csv(store / name)) + "\n")
        if section:
            parts.append(f"\n## {title}\n" + "".join(section))
    if len(parts) == 1:
        parts.append("\nNo comparison runs yet: see docs/reference.md.\n")
    parts.append(budget_section())
    return "".join(parts)


def budget_section() -> str:
    """Retrieval's budget swept (:mod:`memarena.report.budget`), beside native, from the stored
    comparisons and the sweep's rows; empty where no sweep is stored."""
    cover, sweep = budget.load_sweep()
    stored = [comparison.load_stored(c.directory)[0] for c in comparison.STORED.values() if (c.directory / "runs.csv").exists()]
    table = budget.budget_table(cover, sweep, pd.concat(stored, ignore_index=True) if stored else pd.DataFrame())
    if table.empty:
        return ""
    return (f"\n## Retrieval's budget swept (`results/{budget.BUDGET_DIR.name}/`)\n\n"
            "Where 8 uniform picks lose evidence, the picks swept to K = 16 and 32, beside native's window.\n\n"
            + budget.budget_markdown(table) + "\n")
