"""Retrieval's budget swept: ``K`` uniform picks (8, 16, 32) on the tasks where 8 picks lose evidence.

Two measurements per (task, K), stored under ``results/retrieval-budget/`` for the report's table
(:mod:`memarena.report.budget`):

* ``coverage.csv``: :func:`memarena.reference.mechanism.retrieval_coverage` at each K on held-out
  recorded episodes (the share of memory-dependent decisions whose picks hold a frame of every piece of
  evidence);
* ``runs.csv``: closed-loop rows of the shipped retrieval reader read through ``K`` picks
  (``--memory-option k=K``), one per episode, with a ``k`` column. The reader was trained through 8
  picks; a frame set is unordered, so it reads any number, and reading more of them is what the sweep
  asks of the interface, not of a retrained reader. ``K = 8`` is the stored comparison's retrieval row
  (``results/comparison-long/``, ``results/comparison-late/``), which the report reads from there.

The runs go through the real runner, resumable; rows do not depend on the number of workers.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from memarena.checkpoints import shipped_checkpoint
from memarena.reference.comparison import summary_line
from memarena.reference.mechanism import retrieval_coverage
from memarena.report.budget import BUDGET_DIR, KS
from memarena.report.comparison import RUN_COLUMNS, answer_changes
from memarena.run.runner import RunConfig, run

SWEPT = tuple(k for k in KS if k != 8)  # K = 8 is the comparison's own retrieval row


def run_name(suite: str, k: int, episodes: int, checkpoints: Path | None = None) -> str:
    return f"ksweep-{suite}-retrieval-k{k}-n{episodes}" + (f"-{Path(checkpoints).name}" if checkpoints else "")


def run_sweep(suite: str, tasks: tuple[str, ...], episodes: int = 20, ks: tuple[int, ...] = SWEPT,
              output: Path = Path("results/runs"), workers: int | str = "auto", log=print,
              checkpoints: Path | None = None) -> list[Path]:
    """Runs (or resumes) the shipped retrieval reader through ``k`` picks on ``tasks``, one run per K.
    With ``checkpoints`` (a folder of readers named as the shipped ones), the reader there, under run
    names that end with the folder's name, as :func:`memarena.reference.comparison.run_rows` does."""
    reader = {} if checkpoints is None else {"checkpoint": str(shipped_checkpoint(suite, "retrieval", checkpoints))}
    dirs = []
    for k in ks:
        s = run(RunConfig(suite=suite, tasks=tuple(tasks), episodes=episodes, output=Path(output), resume=True,
                          workers=workers, run_name=run_name(suite, k, episodes, checkpoints), policy="retrieval",
                          actor="reference", actor_options={"memory": "retrieval"} | reader,
                          memory_options={"k": int(k)}))
        log(summary_line(f"retrieval k={k}", s))
        dirs.append(s.run_dir)
    return dirs


def coverage(data: dict[str, Path], ks: tuple[int, ...] = KS) -> pd.DataFrame:
    """``retrieval_coverage`` of every K on the held-out episodes of each suite (``{suite: folder}``), for
    the tasks where 8 picks lose evidence (coverage below 1 at K = 8): the tasks the sweep is about."""
    out = [retrieval_coverage(folder, suite, k).assign(suite=suite, k=k) for suite, folder in data.items() for k in ks]
    table = pd.concat(out, ignore_index=True)
    lossy = set(table.loc[(table["k"] == 8) & (table["covered"] < 1), "task"])
    table = table[table["task"].isin(lossy)]
    return table[["suite", "task", "k", "decisions", "episodes", "covered", "cue_frames", "samples"]].reset_index(drop=True)


def store(run_dirs: list[Path], cover: pd.DataFrame, directory: Path = BUDGET_DIR) -> None:
    """Writes ``runs.csv`` (the sweep's rows, ``k`` from each run's memory options) and ``coverage.csv``."""
    from memarena.run.results import load_runs, read_manifest

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    parts = []
    for d in run_dirs:
        k = int(read_manifest(Path(d)).get("config", {}).get("memory_options", {}).get("k", 8))
        parts.append(load_runs([d]).rows.assign(k=k))
    rows = pd.concat(parts, ignore_index=True)
    rows = rows.assign(answer_changes=rows["info"].map(answer_changes))
    cols = [c for c in RUN_COLUMNS if c in rows.columns] + ["k"]
    rows[cols].sort_values(["k", "task", "episode_index"]).to_csv(directory / "runs.csv", index=False)
    cover.sort_values(["suite", "task", "k"]).to_csv(directory / "coverage.csv", index=False)


def reproduce(tasks: dict[str, tuple[str, ...]], probe_data: dict[str, Path], episodes: int = 20,
              ks: tuple[int, ...] = SWEPT, output: Path = Path("results/runs"), directory: Path = BUDGET_DIR,
              log=print, checkpoints: Path | None = None) -> None:
    """Runs (or resumes) the sweep on ``tasks`` (``{suite: tasks}``), measures the coverage of every K on
    ``probe_data`` (``{suite: held-out folder}``) and writes the stored form under ``directory``.
    ``checkpoints``: a folder holding a retrieval reader not shipped yet (:func:`run_sweep`)."""
    dirs = [d for suite, names in tasks.items()
            for d in run_sweep(suite, names, episodes, ks, output, log=log, checkpoints=checkpoints)]
    store(dirs, coverage(probe_data), directory)
    log(f"wrote {directory}")
