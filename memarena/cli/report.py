"""``memarena report``: tables, figures and the leaderboard from run directories and published data."""

from __future__ import annotations

from pathlib import Path

import typer

from memarena.cli.app import app, console, out
from memarena.cli.options import PluginOpt
from memarena.errors import UsageError
from memarena.registry import load_plugins
from memarena.report.render import render_report


@app.command()
def report(
    runs: list[Path] = typer.Argument(None, help="Run directories or folders holding them (default: results/runs)."),
    output: Path = typer.Option(Path("reports"), "--output", "-o", help="Where the report files go."),
    plugin: list[str] = PluginOpt,
) -> None:
    """Render tables of reproduced runs (and published baselines) into OUTPUT."""
    load_plugins(plugin)
    missing = [str(p) for p in runs or [] if not Path(p).exists()]
    if missing:
        raise UsageError(f"no such run directory: {', '.join(missing)}")
    if not runs and not Path("results/runs").exists():
        console.print("note: no runs under results/runs; the report holds the published baselines only")
    result = render_report(runs or [Path("results/runs")], output)
    shown = [p for p in result.written if Path(p).name in ("index.html", "summary.md", "leaderboard.md", "tables.md")]
    out.print(f"wrote {len(result.written)} files to {output}/: " + ", ".join(Path(p).name for p in shown))
    for note in result.warnings:
        console.print(f"[yellow]warning:[/] {note}")
    for problem in result.problems:
        console.print(f"[red]error:[/] {problem}")
    if result.problems:
        raise typer.Exit(1)
