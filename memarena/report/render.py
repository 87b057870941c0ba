"""``memarena report``: the paper's tables, radar plot and leaderboard, with reproduced runs added.

Pure functions build the content (:func:`build_report`: tables, leaderboard, recomputation, paired
differences, figures); :func:`render_report` alone reads run directories and writes files::

    summary.md                 reproduced runs by suite, category and task (every suite, toy included)
    tables.md, tables.tex      every paper table in Markdown / LaTeX
    tables/<name>.md, .tex     one table each (LaTeX: booktabs, needs \\usepackage[table]{xcolor})
    radar.png, radar.pdf       headline score per suite
    robomme_categories.png/.pdf
    recomputation.md           printed averages that their parts do not reproduce (memarena.report.published)
    leaderboard.md, .json      ranked per suite, reported vs reproduced
    paired.md                  paired differences (only when two columns share EpisodeKeys)
    index.html                 all of it, self-contained (PNG embedded as base64)
"""

from __future__ import annotations

import base64
import html
import io
import re
from dataclasses import dataclass, field
from pathlib import Path
from string import Template

import pandas as pd

from memarena.report import comparison, paired
from memarena.report import leaderboard as lb
from memarena.report.published import audit_averages, load_columns, load_published, validate
from memarena.report.summary import summarize, to_markdown
from memarena.report.tables import Cell, Table, TableRow, build_tables
from memarena.run.results import load_runs

__all__ = ["ReportResult", "ReportContent", "build_report", "render_report", "table_markdown", "table_latex",
           "table_html", "recomputation_markdown"]

TEMPLATES = Path(__file__).resolve().parent / "templates"  # package data (pyproject: templates/*.html)
LEGEND = ("Bold = rank 1, underline = rank 2 among ranked rows (recomputed). *ref.* rows are references, "
          "unranked. † = reproduced with memarena: success % [Wilson 95%] n = counted episodes (stages for CSR).")


@dataclass
class ReportResult:
    written: list[Path] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


@dataclass
class ReportContent:
    tables: list[Table]
    board: dict
    checks: list  # memarena.report.published.Check
    diffs: list  # memarena.report.paired.PairedDifference
    figures: dict  # name -> matplotlib Figure


def _name(table: Table) -> str:
    return table.table.removeprefix("tab:")


# ------------------------------------------------------------------------------------- markdown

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


def _label(row: TableRow, cite: str = "md", dagger: bool = True) -> str:
    """The Method cell: printed name, citation on its first row, and the reference / reproduced marks."""
    tex = cite == "tex"
    label = tex_escape(row.label) if tex else row.label
    if row.citation:
        label += f"~\\citep{{{row.citation}}}" if tex else f" [{row.citation}]"
    if row.reproduced:
        why = row.provenance["unranked_reason"]
        label = ("$^\\dagger$" if tex else "†") * dagger + label
        label += "" if row.ranked else f" (unranked: {tex_escape(why) if tex else why})"
    elif row.kind == "reference":
        label += " (ref.)"
    return label


def _label_cells(table: Table, row: TableRow, cite: str = "md") -> list[str]:
    if not table.memory_layout:
        return [_label(row, cite)]
    esc = tex_escape if cite == "tex" else str
    memory = ("$^\\dagger$reproduced" if cite == "tex" else "†reproduced") if row.reproduced else esc(row.group)
    return [memory, _label(row, cite, dagger=False), esc(row.integration)]


def _label_headers(table: Table) -> list[str]:
    return ["Memory", "Method", "Integr./VLM"] if table.memory_layout else ["Method"]


def _groups(rows: list[TableRow]):
    """Consecutive runs of rows with the same group: (group, rows)."""
    out: list[tuple[str, list[TableRow]]] = []
    for r in rows:
        if out and out[-1][0] == r.group:
            out[-1][1].append(r)
        else:
            out.append((r.group, [r]))
    return out


def _footnotes(table: Table) -> list[str]:
    notes = []
    for r in table.rows:
        if r.reproduced:
            p = r.provenance
            notes.append(f"† {r.label}: runs {', '.join(p['run_ids']) or '?'}; "
                         f"git {', '.join(p['git_shas']) or '?'}; "
                         f"checkpoint {', '.join(s[:12] for s in p['checkpoint_sha256']) or '-'}; "
                         f"protocol {', '.join(p['protocol_hash']) or '-'}; {p['episodes']} counted episodes, "
                         f"{p['infra_errors']} infrastructure errors excluded; "
                         f"{'standard protocol' if p['on_protocol'] else 'OFF PROTOCOL, unranked'}.")
    return notes


def table_markdown(table: Table) -> str:
    """One table in the paper's layout as GitHub Markdown."""
    heads = _label_headers(table) + [c.column for c in table.columns]
    lines = [f"### {table.title} (`{table.table}`)\n\n", "| " + " | ".join(heads) + " |\n",
             "|" + "---|" * len(_label_headers(table)) + "---:|" * len(table.columns) + "\n"]
    blank = [""] * (len(heads) - 1)
    for group, rows in _groups(table.rows):
        if group and not table.memory_layout:
            lines.append("| " + " | ".join([f"*{group}*", *blank]) + " |\n")
        for r in rows:
            cells = [_md_value(r.cells[c.column], r.kind == "reference") if c.column in r.cells else ""
                     for c in table.columns]
            lines.append("| " + " | ".join(_label_cells(table, r) + cells) + " |\n")
    lines.append(f"\n{LEGEND}\n")
    lines.extend(f"\n{n}\n" for n in _footnotes(table))
    return "".join(lines)


# ---------------------------------------------------------------------------------------- latex

_TEX_ESCAPES = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_", "{": r"\{",
                "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}", "†": r"$^\dagger$",
                "–": "--", "−": "$-$"}


def tex_escape(text: str) -> str:
    return "".join(_TEX_ESCAPES.get(ch, ch) for ch in str(text))


def _tex_value(cell: Cell) -> str:
    text = tex_escape(cell.text)
    if cell.emphasis == "bold":
        text = f"\\textbf{{{text}}}"
    elif cell.emphasis == "underline":
        text = f"\\underline{{{text}}}"
    if cell.estimate is not None:
        e = cell.estimate
        text += f"{{\\tiny\\,[{e.low:.1f}, {e.high:.1f}], $n$={e.n}}}"
    return text


def _tex_label_cells(table: Table, row: TableRow) -> list[str]:
    return _label_cells(table, row, cite="tex")


def _tex_group_header(table: Table, offset: int) -> list[str]:
    runs: list[tuple[str, int]] = []
    for c in table.columns:
        if runs and runs[-1][0] == c.group:
            runs[-1] = (c.group, runs[-1][1] + 1)
        else:
            runs.append((c.group, 1))
    if not any(g for g, _ in runs):
        return []
    cells, rules, col = [""] * offset, [], offset + 1
    for g, n in runs:
        cells.append(f"\\multicolumn{{{n}}}{{c}}{{{tex_escape(g)}}}" if g else "")
        if g:
            rules.append(f"\\cmidrule(lr){{{col}-{col + n - 1}}}")
        col += n
    return [" & ".join(cells) + " \\\\", "".join(rules)]


def _row_colour(row: TableRow) -> str:
    if row.kind == "reference":
        return "\\rowcolor{gray!15}\n"
    if row.reproduced:
        return "\\rowcolor{blue!6}\n"
    return "\\rowcolor{orange!15}\n" if row.is_ours and row.ranked else ""


def table_latex(table: Table) -> str:
    """One table in the paper's layout as a booktabs LaTeX table (needs booktabs and xcolor[table])."""
    labels = _label_headers(table)
    width = len(labels) + len(table.columns)
    out = ["% generated by memarena report; needs \\usepackage{booktabs} and \\usepackage[table]{xcolor}",
           "\\begin{table}[t]", "\\centering", "\\scriptsize",
           f"\\caption{{{tex_escape(table.title)}. \\textbf{{Bold}} and \\underline{{underline}}: ranks 1 and 2 "
           "among ranked rows; gray rows are references; $^\\dagger$reproduced with memarena "
           "(Wilson 95\\% interval, $n$ counted episodes).}",
           f"\\label{{{table.table}:memarena}}",
           "\\resizebox{0.99\\linewidth}{!}{",
           f"\\begin{{tabular}}{{{'l' * len(labels)}{'r' * len(table.columns)}}}", "\\toprule"]
    out += _tex_group_header(table, len(labels))
    out.append(" & ".join(labels + [tex_escape(c.header) for c in table.columns]) + " \\\\")
    for group, rows in _groups(table.rows):
        out.append("\\midrule")
        if group and not table.memory_layout:
            out.append(f"\\multicolumn{{{width}}}{{l}}{{\\emph{{{tex_escape(group)}}}}} \\\\")
        for r in rows:
            cells = [_tex_value(r.cells[c.column]) if c.column in r.cells else "" for c in table.columns]
            out.append(_row_colour(r) + " & ".join(_tex_label_cells(table, r) + cells) + " \\\\")
    out += ["\\bottomrule", "\\end{tabular}", "}", "\\end{table}", ""]
    return "\n".join(out)


# ----------------------------------------------------------------------------------------- html

def _html_value(cell: Cell) -> str:
    text = html.escape(cell.text)
    if cell.emphasis == "bold":
        text = f"<strong>{text}</strong>"
    elif cell.emphasis == "underline":
        text = f"<u>{text}</u>"
    if cell.estimate is not None:
        e = cell.estimate
        text += f'<br><span class="ci">[{e.low:.1f}, {e.high:.1f}] n={e.n}</span>'
    return text


def table_html(table: Table) -> str:
    """One table as an HTML ``<table>`` (classes: reference, ours, reproduced, group)."""
    labels = _label_headers(table)
    width = len(labels) + len(table.columns)
    parts = [f'<table class="paper" id="{html.escape(_name(table))}"><caption>{html.escape(table.title)} '
             f'(<code>{html.escape(table.table)}</code>)</caption><thead>']
    if any(c.group for c in table.columns):
        parts.append("<tr>" + f'<th colspan="{len(labels)}"></th>')
        for group, n in _runs([c.group for c in table.columns]):
            parts.append(f'<th colspan="{n}" class="colgroup">{html.escape(group)}</th>')
        parts.append("</tr>")
    parts.append("<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in labels)
                 + "".join(f'<th class="num">{html.escape(c.header)}</th>' for c in table.columns)
                 + "</tr></thead><tbody>")
    for group, rows in _groups(table.rows):
        if group and not table.memory_layout:
            parts.append(f'<tr class="group"><td colspan="{width}">{html.escape(group)}</td></tr>')
        for r in rows:
            cls = {"reference": "reference", "reproduced": "reproduced"}.get(r.kind, "ours" if r.is_ours else "")
            cells = "".join(f"<td>{html.escape(x)}</td>" for x in _label_cells(table, r))
            cells += "".join(f'<td class="num">{_html_value(r.cells[c.column]) if c.column in r.cells else ""}</td>'
                             for c in table.columns)
            parts.append(f'<tr class="{cls}">{cells}</tr>')
    parts.append("</tbody></table>")
    parts.extend(f'<p class="note">{html.escape(n)}</p>' for n in _footnotes(table))
    return "".join(parts)


def _runs(values: list[str]) -> list[tuple[str, int]]:
    out: list[tuple[str, int]] = []
    for v in values:
        if out and out[-1][0] == v:
            out[-1] = (v, out[-1][1] + 1)
        else:
            out.append((v, 1))
    return out


def _inline(text: str) -> str:
    """Escaped text with `code` spans."""
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", html.escape(text))


def _markdown_to_html_table(md: str) -> str:
    """Minimal renderer for the pipe tables this module writes (leaderboard, recomputation, paired)."""
    out, in_table = [], False
    for line in md.splitlines():
        if line.startswith("|") and set(line.replace("|", "").strip()) <= set("-: ") and in_table:
            continue
        if line.startswith("|"):
            cells = [_inline(c.strip()) for c in line.strip().strip("|").split("|")]
            tag = "td" if in_table else "th"
            out.append(("" if in_table else "<table class='plain'>") + "<tr>"
                       + "".join(f"<{tag}>{c}</{tag}>" for c in cells) + "</tr>")
            in_table = True
            continue
        if in_table:
            out.append("</table>")
            in_table = False
        if line.startswith("# "):
            continue  # the section already has its title
        if line.startswith("#"):
            level = min(len(line) - len(line.lstrip("#")) + 1, 4)
            out.append(f"<h{level}>{_inline(line.lstrip('#').strip())}</h{level}>")
        elif line.strip():
            out.append(f"<p>{_inline(line)}</p>")
    if in_table:
        out.append("</table>")
    return "\n".join(out)


# -------------------------------------------------------------------------------- recomputation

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


# ---------------------------------------------------------------------------------------- build

def build_report(published: pd.DataFrame, columns: pd.DataFrame, runs: pd.DataFrame) -> ReportContent:
    """Everything the report shows, as data and figures (no files)."""
    from memarena.report import plots  # matplotlib is imported only when a report is built

    tables = build_tables(published, columns, runs)
    board = lb.leaderboard(tables)
    figures = {"radar": plots.radar(plots.radar_data(board))}
    robomme = next((t for t in tables if t.table == "tab:robomme"), None)
    if robomme is not None:
        figures["robomme_categories"] = plots.robomme_categories(plots.category_data(robomme))
    return ReportContent(tables, board, audit_averages(published, columns), paired.paired_differences(runs), figures)


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=130)
    return buf.getvalue()


def index_html(content: ReportContent, pngs: dict[str, bytes], summary_md: str) -> str:
    """``reports/index.html``: self-contained (images inline as base64, no external resources)."""
    figs = "".join(f'<figure><img alt="{name}" src="data:image/png;base64,{base64.b64encode(data).decode()}">'
                   f"<figcaption>{name}.png</figcaption></figure>" for name, data in pngs.items())
    sections = {
        "figures": figs,
        "leaderboard": _markdown_to_html_table(lb.to_markdown(content.board)),
        "tables": f"<p>{html.escape(LEGEND)}</p>" + "".join(table_html(t) for t in content.tables),
        "recomputation": _markdown_to_html_table(recomputation_markdown(content.checks)
                                                 + emphasis_markdown(content.tables)),
        "paired": _markdown_to_html_table(paired.to_markdown(content.diffs)) if content.diffs else "",
        "runs": _markdown_to_html_table(summary_md),
    }
    nav = "".join(f'<a href="#{k}">{k}</a>' for k, v in sections.items() if v)
    body = "".join(f'<section id="{k}"><h2>{k.capitalize()}</h2>{v}</section>' for k, v in sections.items() if v)
    template = Template((TEMPLATES / "report.html").read_text(encoding="utf-8"))
    return template.substitute(title="memarena report", nav=nav, body=body)


def _summary_markdown(rows: pd.DataFrame) -> str:
    parts = ["# Reproduced runs\n"]
    if rows.empty:
        parts.append("No reproduced runs found.\n")
    for by in ("suite", "category", "task"):
        parts.append(f"\n## Success by {by}\n\n")
        parts.append(to_markdown(summarize(rows, by), by))
    return "".join(parts)


def comparison_markdown(rows: pd.DataFrame) -> str:
    """The controlled comparison of interfaces on MIKASA: from local reference-reader runs when there
    are any, and from the stored measured runs under ``results/comparison/`` (with their run ids)."""
    parts = ["# Controlled comparison of memory interfaces (MIKASA-Robo, reference reader)\n"]
    store = comparison.COMPARISON_DIR
    local = rows[(rows["suite"] == "mikasa") & rows["actor"].isin(["reference", "oracle"])] if not rows.empty else rows
    stored, probe = comparison.load_stored(store) if (store / "runs.csv").exists() else (None, None)
    if not local.empty:
        parts.append("\n## Reproduced runs in this report\n\n" + comparison.to_markdown(comparison.comparison_table(local, probe)))
    if stored is not None:
        runs = ", ".join(sorted(stored["run_id"].unique()))
        parts.append(f"\n## Stored runs (`results/comparison/`, runs {runs})\n\n"
                     + comparison.to_markdown(comparison.comparison_table(stored, probe)))
    if len(parts) == 1:
        parts.append("\nNo comparison runs yet: see docs/reference.md.\n")
    return "".join(parts)


def render_report(run_paths: list[Path], output: Path) -> ReportResult:
    """Reads runs (missing paths are skipped) and ``results/published``; writes the report into ``output``."""
    result = ReportResult()
    output = Path(output)
    loaded = load_runs([p for p in run_paths if Path(p).exists()])
    result.problems.extend(loaded.problems)
    result.warnings.extend(loaded.warnings)
    published, columns = load_published(), load_columns()
    result.problems.extend(f"results/published: {p}" for p in validate(published, columns))
    content = build_report(published, columns, loaded.rows)
    summary = _summary_markdown(loaded.rows)
    pngs = {name: _png(fig) for name, fig in content.figures.items()}
    files: dict[str, str | bytes] = {
        "summary.md": summary,
        "tables.md": "# Tables\n\n" + "\n\n".join(table_markdown(t) for t in content.tables),
        "tables.tex": "\n".join(table_latex(t) for t in content.tables),
        "recomputation.md": recomputation_markdown(content.checks) + emphasis_markdown(content.tables),
        "leaderboard.md": lb.to_markdown(content.board), "leaderboard.json": lb.to_json(content.board),
    }
    for t in content.tables:
        files[f"tables/{_name(t)}.md"] = table_markdown(t)
        files[f"tables/{_name(t)}.tex"] = table_latex(t)
    for name, fig in content.figures.items():
        files[f"{name}.png"] = pngs[name]
        buf = io.BytesIO()
        fig.savefig(buf, format="pdf")
        files[f"{name}.pdf"] = buf.getvalue()
    if content.diffs:
        files["paired.md"] = paired.to_markdown(content.diffs)
    files["comparison.md"] = comparison_markdown(loaded.rows)
    files["index.html"] = index_html(content, pngs, summary)
    for rel, data in files.items():
        path = output / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data) if isinstance(data, bytes) else path.write_text(data, encoding="utf-8")
        result.written.append(path)
    return result
