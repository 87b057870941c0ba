"""The ``memarena`` command line. Each command parses flags, builds a config and calls the library;
domain errors become one clear line and an exit code (2 for bad input)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Optional

import typer
import yaml
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from . import registry
from .errors import MemarenaError, UsageError
from .registry import ACTORS, MEMORY, SUITES, load_plugins

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False, help="Benchmark the memory interfaces of VLA robot policies.")
console = Console(stderr=True)
out = Console()

PluginOpt = typer.Option([], "--plugin", help="Import MODULE first (it may register suites, memories, actors).")


def _options(pairs: list[str]) -> dict[str, Any]:
    parsed = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise UsageError(f"expected KEY=VALUE, got {pair!r}")
        parsed[key] = yaml.safe_load(value)
    return parsed


def _load_yaml(path: Optional[Path]) -> dict[str, Any]:
    if path is None:
        return {}
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise UsageError(f"cannot read config {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise UsageError(f"config {path} must be a mapping of run options, got {type(data).__name__}")
    return data


def build_run_config(flags: dict[str, Any], config_file: Optional[Path]):
    """YAML values first, then every flag the user actually gave (flags override the file)."""
    from .runner import RunConfig

    fields = set(RunConfig.__dataclass_fields__)
    merged = _load_yaml(config_file)
    unknown = set(merged) - fields - {"url"}
    if unknown:
        raise UsageError(f"unknown keys in {config_file}: {sorted(unknown)}; known: {sorted(fields)}")
    merged.update({k: v for k, v in flags.items() if v is not None})
    if "url" in merged:
        merged.setdefault("actor_options", {})["url"] = merged.pop("url")
    if isinstance(merged.get("tasks"), str):
        merged["tasks"] = tuple(t.strip() for t in merged["tasks"].split(",") if t.strip())
    elif merged.get("tasks"):
        merged["tasks"] = tuple(merged["tasks"])
    if "output" in merged:
        merged["output"] = Path(merged["output"])
    if "suite" not in merged:
        raise UsageError("--suite is required (or `suite:` in --config)")
    return RunConfig(**merged)


@app.command()
def run(
    suite: Optional[str] = typer.Option(None, "--suite", "-s", help="Suite name (see `memarena ls suites`)."),
    policy: Optional[str] = typer.Option(None, "--policy", "-p", help="Memory interface (see `memarena ls memory`)."),
    actor: Optional[str] = typer.Option(None, "--actor", "-a", help="Actor turning contexts into actions."),
    tasks: Optional[str] = typer.Option(None, "--tasks", help="Comma-separated task names (default: all)."),
    episodes: Optional[int] = typer.Option(None, "--episodes", help="Episodes per task (default: the protocol's)."),
    limit: Optional[int] = typer.Option(None, "--limit", help="Run only the first N planned episodes."),
    workers: Optional[int] = typer.Option(None, "--workers", "-j", help="Worker processes, one simulator each."),
    intervene: Optional[str] = typer.Option(None, "--intervene", help="History intervention, e.g. mask:10-20s."),
    url: Optional[str] = typer.Option(None, "--url", help="Policy server for remote actors, ws://host:port."),
    resume: bool = typer.Option(False, "--resume", help="Continue a run: skip episodes that have a row."),
    retry_errors: bool = typer.Option(False, "--retry-errors", help="With --resume, also re-run crashed episodes."),
    output: Optional[Path] = typer.Option(None, "--output", "-o", help="Directory the run directory goes under."),
    run_name: Optional[str] = typer.Option(None, "--run-name", help="Name of the run directory (default: derived)."),
    memory_option: list[str] = typer.Option([], "--memory-option", help="KEY=VALUE passed to the memory interface."),
    actor_option: list[str] = typer.Option([], "--actor-option", help="KEY=VALUE passed to the actor."),
    config: Optional[Path] = typer.Option(None, "--config", help="YAML file of run options; flags override it."),
    plugin: list[str] = PluginOpt,
    adapter_option: list[str] = typer.Option([], "--adapter-option", help="KEY=VALUE passed to the suite's adapter."),
    backend: Optional[str] = typer.Option(None, "--backend", help="local (processes on this machine) | ray."),
    ray_address: Optional[str] = typer.Option(None, "--ray-address", help="Ray cluster to join (default: $RAY_ADDRESS, else a local Ray)."),
    ray_runtime_env: Optional[str] = typer.Option(None, "--ray-runtime-env", help="Ray runtime_env for the actors: JSON/YAML text or a file."),
    retries: Optional[int] = typer.Option(None, "--retries", help="Re-runs of an episode whose worker died (default 2)."),
    episode_timeout: Optional[float] = typer.Option(None, "--episode-timeout", help="Seconds an episode may run before its worker is killed (a hung simulator); it is then retried like a dead worker (default: no limit)."),
    shard_id: Optional[int] = typer.Option(None, "--shard-id", help="Run shard I of --num-shards (keys I, I+N, ...)."),
    num_shards: Optional[int] = typer.Option(None, "--num-shards", help="Split the plan into N round-robin shards."),
    record_video: Optional[str] = typer.Option(None, "--record-video", help="none | failures | all | first:N (per task)."),
) -> None:
    """Run a suite's episodes with a memory interface and an actor; one parquet row per episode.

    Example: memarena run --suite mikasa --tasks RememberColor3-VLA-v0 --episodes 2 --actor oracle
    """
    from .runner import ResultsWriteError
    from .runner import run as run_suite

    flags = dict(suite=suite, policy=policy, actor=actor, tasks=tasks, episodes=episodes, limit=limit, workers=workers,
                 intervention=intervene, url=url, resume=resume or None, retry_errors=retry_errors or None,
                 output=output, run_name=run_name, plugins=tuple(plugin) or None,
                 memory_options=_options(memory_option) or None, actor_options=_options(actor_option) or None,
                 adapter_options=_options(adapter_option) or None, backend=backend, ray_address=ray_address,
                 ray_runtime_env=_runtime_env(ray_runtime_env), retries=retries, episode_timeout_s=episode_timeout,
                 shard_id=shard_id,
                 num_shards=num_shards, record_video=record_video)
    cfg = build_run_config(flags, config)
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("success {task.fields[rate]}"), TextColumn("errors {task.fields[errs]}"),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=console, transient=False) as progress:
        bar: dict[str, Any] = {}

        def on_row(s) -> None:
            if "id" not in bar:
                return
            rate = f"{s.successes}/{s.counted}" if s.counted else "–"
            progress.update(bar["id"], completed=s.already_done + s.ran, rate=rate, errs=f"{s.errors}+{s.infra_errors} infra")

        from .runner import prepare

        prepared = prepare(cfg)
        shard = f" · shard {cfg.shard_id}/{cfg.num_shards}" if cfg.num_shards > 1 else ""
        bar["id"] = progress.add_task(f"{cfg.suite} · {cfg.policy} · {prepared.config.actor}{shard}", total=len(prepared.keys),
                                      completed=prepared.already_done, rate="–", errs="0")
        try:
            summary = run_suite(cfg, on_row=on_row, prepared=prepared)
        except ResultsWriteError as exc:
            progress.stop()
            if exc.summary is not None:
                _print_summary(exc.summary)
            raise
    _print_summary(summary)
    if summary.worker_deaths:
        out.print(f"worker deaths: {summary.worker_deaths} (each replaced); episodes re-run after one: {summary.retried}")
    if summary.interrupted:
        console.print(f"[yellow]interrupted[/]; continue with the same command plus --resume")
        raise typer.Exit(130)


def _runtime_env(text: Optional[str]) -> Optional[dict]:
    """``--ray-runtime-env``: a JSON/YAML mapping, inline or in a file."""
    if not text:
        return None
    path = Path(text)
    if path.is_file():
        return _load_yaml(path)
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise UsageError(f"--ray-runtime-env must be a JSON/YAML mapping or a file holding one: {exc}") from exc
    if not isinstance(value, dict):
        raise UsageError(f"--ray-runtime-env must be a mapping such as '{{\"env_vars\": {{\"A\": \"1\"}}}}', got {text!r}")
    return value


@app.command()
def merge(
    runs: list[Path] = typer.Argument(..., help="Run directories (shards of one run), or folders holding them."),
    output: Path = typer.Option(..., "--output", "-o", help="The merged run directory to write."),
    as_json: bool = typer.Option(False, "--json", help="Print the merge result as JSON."),
) -> None:
    """Merge shards (or copies) of one run into OUTPUT, one row per EpisodeKey.

    Exits 1 while episodes are missing and prints the exact commands that complete them.
    """
    from .shards import merge_runs, summary_lines, to_json

    result = merge_runs(list(runs), output)
    for problem in result.problems:
        console.print(f"[yellow]warning:[/] {problem}")
    for conflict in result.conflicts:
        console.print(f"[red]conflict:[/] {conflict}")
    if as_json:
        out.print_json(to_json(result))
    else:
        for line in summary_lines(result):
            out.print(line, markup=False, highlight=False, soft_wrap=True)
    if not result.complete:
        raise typer.Exit(1)


def _print_summary(s) -> None:
    rate = f"{100 * s.successes / s.counted:.1f}% ({s.successes}/{s.counted})" if s.counted else "–"
    out.print(f"rows: {s.run_dir}/episodes  planned {s.planned}, ran {s.ran}, already done {s.already_done}")
    out.print(f"success {rate}; crashed {s.errors}; infrastructure errors {s.infra_errors} (excluded from rates)")


@app.command("ls")
def ls(
    what: str = typer.Argument("suites", help="suites | tasks | memory | actors"),
    suite: Optional[str] = typer.Option(None, "--suite", "-s", help="With `tasks`: the suite to list."),
    plugin: list[str] = PluginOpt,
) -> None:
    """List registered suites (with task counts), a suite's tasks, memory interfaces or actors."""
    load_plugins(plugin)
    kinds = {"suites": SUITES, "memory": MEMORY, "actors": ACTORS}
    if what == "tasks":
        names = [suite] if suite else SUITES.names()
        table = Table("suite", "task", "category", "episodes", "max steps")
        for name in names:
            card = SUITES.get(name).card
            for t in card.tasks[:200] if not suite else card.tasks:
                table.add_row(name, t.name, t.category, str(t.episodes), str(t.max_steps))
        out.print(table)
    elif what == "suites":
        table = Table("suite", "tasks", "episodes", "categories", "metric", "title")
        for column in table.columns[:5]:
            column.no_wrap = True
        table.columns[5].overflow = "ellipsis"
        for name in SUITES.names():
            try:
                card = SUITES.get(name).card
            except Exception as exc:  # noqa: BLE001 - one broken plugin must not hide the others
                table.add_row(name, "", "", "", "", f"[red]cannot load: {type(exc).__name__}: {exc}[/]")
                continue
            table.add_row(name, str(len(card.tasks)), str(card.total_episodes), str(len(card.categories)), card.metric,
                          card.title)
        out.print(table)
    elif what in kinds:
        reg = kinds[what]
        table = Table("name", "object", "from")
        for name in reg.names():
            table.add_row(name, reg.path(name), reg.origin(name))
        out.print(table)
    else:
        from .errors import UnknownName

        raise UnknownName("listing", what, ["suites", "tasks", "memory", "actors"])


@app.command()
def validate(
    config: Optional[Path] = typer.Option(None, "--config", help="A run config YAML to check."),
    suite: Optional[str] = typer.Option(None, "--suite", "-s"),
    policy: Optional[str] = typer.Option(None, "--policy", "-p"),
    actor: Optional[str] = typer.Option(None, "--actor", "-a"),
    plugin: list[str] = PluginOpt,
) -> None:
    """Check that a configuration's names resolve and every registered card is well formed."""
    from .validate import validate_all

    load_plugins(plugin)
    problems = validate_all(_load_yaml(config) | {k: v for k, v in dict(suite=suite, policy=policy, actor=actor).items() if v})
    for p in problems:
        console.print(f"[red]✗[/] {p}")
    if problems:
        raise typer.Exit(2)
    out.print("[green]✓[/] configuration and registries are valid")


@app.command()
def report(
    runs: list[Path] = typer.Argument(None, help="Run directories or folders holding them (default: results/runs)."),
    output: Path = typer.Option(Path("reports"), "--output", "-o", help="Where the report files go."),
) -> None:
    """Render tables of reproduced runs (and published baselines) into OUTPUT."""
    from .report import render_report

    result = render_report(runs or [Path("results/runs")], output)
    shown = [p for p in result.written if Path(p).name in ("index.html", "summary.md", "leaderboard.md", "tables.md")]
    out.print(f"wrote {len(result.written)} files to {output}/: " + ", ".join(Path(p).name for p in shown))
    for problem in result.problems:
        console.print(f"[red]error:[/] {problem}")
    if result.problems:
        raise typer.Exit(1)


@app.command()
def doctor(suite: str = typer.Argument(..., help="Suite name.")) -> None:
    """Say what a suite needs, what is installed, and how to install what is missing."""
    from .doctor import checks

    spec = SUITES.get(suite)
    results = checks(spec)
    table = Table("requirement", "status", "found", "fix")
    for column in table.columns:
        column.overflow = "fold"  # fix commands must stay whole to be copied
    for c in results:
        table.add_row(c.name, "[green]ok[/]" if c.ok else "[red]missing[/]", c.detail, c.fix)
    out.print(table)
    if not all(c.ok for c in results):
        raise typer.Exit(2)


@app.command()
def serve(
    actor: str = typer.Option(..., "--actor", "-a", help="Actor to serve (see `memarena ls actors`)."),
    suite: str = typer.Option(..., "--suite", "-s", help="Suite whose action spec and memory config it serves."),
    port: int = typer.Option(8765, "--port", help="TCP port."),
    host: str = typer.Option("127.0.0.1", "--host", help="Interface to bind; loopback by default."),
    policy: Optional[str] = typer.Option(None, "--policy", "-p", help="Memory interface the server keeps, if any."),
    actor_option: list[str] = typer.Option([], "--actor-option", help="KEY=VALUE passed to the actor."),
    memory_option: list[str] = typer.Option([], "--memory-option", help="KEY=VALUE passed to the server's memory."),
    max_message_mb: Optional[int] = typer.Option(None, "--max-message-mb",
                                                 help="Largest message accepted, in MiB (default 64 or MEMARENA_MAX_MESSAGE_BYTES)."),
    serial: Optional[bool] = typer.Option(None, "--serial/--concurrent", help="Serve one connection at a time."),
    plugin: list[str] = PluginOpt,
) -> None:
    """Serve an actor over WebSocket + msgpack for `--actor remote --url ws://HOST:PORT`."""
    from .serve import serve_forever

    load_plugins(plugin)
    serve_forever(actor=actor, suite=suite, host=host, port=port, policy=policy, actor_options=_options(actor_option),
                  memory_options=_options(memory_option), max_message_bytes=None if max_message_mb is None else max_message_mb << 20, serial=serial)


def main() -> None:
    try:
        code = app(standalone_mode=False)
        sys.exit(code if isinstance(code, int) else 0)
    except MemarenaError as exc:
        console.print(f"[red]error:[/] {exc}")
        sys.exit(exc.exit_code)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.Abort:
        console.print("aborted")
        sys.exit(130)
    except Exception as exc:  # click's usage errors
        import click

        if isinstance(exc, click.ClickException):
            exc.show()
            sys.exit(exc.exit_code)
        raise


from .commands import reference as _reference  # noqa: E402,F401 - registers collect/train/probe

__all__ = ["app", "main", "registry"]
