"""The ``memarena`` Typer app, its two consoles and the one error boundary every command shares."""

from __future__ import annotations

import sys

import click
import typer
from rich.console import Console

from memarena.errors import MemarenaError

try:  # typer >= 0.2x parses with its own copy of click; older typer uses click itself
    from typer._click import exceptions as _typer_click
except ImportError:  # pragma: no cover
    _typer_click = click.exceptions
USAGE_ERRORS = tuple({click.ClickException, _typer_click.ClickException})
ABORTS = tuple({typer.Abort, click.exceptions.Abort, getattr(_typer_click, "Abort", typer.Abort)})

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False, rich_markup_mode="rich",
                  help="Benchmark the memory interfaces of VLA robot policies.")
console = Console(stderr=True)  # messages and progress
out = Console()  # results


def main() -> None:
    """Entry point: domain errors become one clear line and their exit code (2 for bad input)."""
    try:
        code = app(standalone_mode=False)
        sys.exit(code if isinstance(code, int) else 0)
    except MemarenaError as exc:
        console.print(f"[red]error:[/] {exc}")
        sys.exit(exc.exit_code)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except ABORTS:
        console.print("aborted")
        sys.exit(130)
    except USAGE_ERRORS as exc:
        sys.exit(_usage_error(exc))


def _usage_error(exc: Exception) -> int:
    """One line for a usage error (an unknown flag or command, a value of the wrong type), no traceback."""
    if type(exc).__name__ == "NoArgsIsHelpError":  # `memarena` or `memarena run` alone: the help is shown
        return 2
    names, ctx = [], getattr(exc, "ctx", None)
    while ctx is not None and ctx.parent is not None:
        names.append(ctx.info_name)
        ctx = ctx.parent
    where = " ".join(["memarena", *reversed(names)])
    console.print(f"[red]error:[/] {exc.format_message()} (see '{where} --help')", highlight=False)
    return int(getattr(exc, "exit_code", 2) or 2)
