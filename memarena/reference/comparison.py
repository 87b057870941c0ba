"""Producing the controlled comparison of memory interfaces (paper, "Controlled Comparison of Memory
Interfaces") at small scale on a CPU: closed-loop runs of every row through the real runner, probes
on held-out recorded episodes, and the stored form under ``results/comparison/``. The table itself
is :mod:`memarena.report.comparison`'s.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from memarena.checkpoints import SHIPPED_MEMORIES, shipped_checkpoint
from memarena.reference.probe import probe
from memarena.report.comparison import COMPARISON_DIR, NO_READER, RUN_COLUMNS, answer_changes, label, load_stored
from memarena.run.runner import RunConfig, RunSummary, run

# the ceiling's and the floor's rows share policy and actor: run_id makes the stored order one order
RUN_ORDER = ["policy", "actor", "task", "episode_index", "run_id"]


def store(rows: pd.DataFrame, probe: pd.DataFrame | None, directory: Path = COMPARISON_DIR) -> None:
    """Writes the stored form the report reads (:mod:`memarena.report.comparison`); ``probe=None``
    leaves the stored probe table as it is, byte for byte."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    rows = rows.assign(answer_changes=rows["info"].map(answer_changes)) if "info" in rows else rows
    cols = [c for c in RUN_COLUMNS if c in rows.columns]
    rows[cols].sort_values(RUN_ORDER).to_csv(directory / "runs.csv", index=False)
    if probe is not None:
        probe.to_csv(directory / "probe.csv", index=False)



TASKS = ("RememberColor3-VLA-v0", "RememberColor5-VLA-v0", "RememberColor9-VLA-v0", "InterceptMedium-VLA-v0")
INTERFACES = SHIPPED_MEMORIES  # every interface with a shipped reader is a row


def row_configs(suite: str = "mikasa", checkpoints: Path | None = None) -> dict[str, dict]:
    """The comparison's runs: label -> RunConfig fields (policy, actor, actor/memory options). The
    readers are the shipped ones, or with ``checkpoints`` the files of the same names in that folder."""
    rows: dict[str, dict] = {
        "oracle": {"policy": "current", "actor": "oracle"},
        "ceiling": {"policy": "current", "actor": "reference", "actor_options": {"latent": "true"}},
    }
    for m in INTERFACES:
        ckpt = str(shipped_checkpoint(suite, m, checkpoints))
        rows[m] = {"policy": m, "actor": "reference",
                   "actor_options": {"memory": m} | ({"checkpoint": ckpt} if checkpoints is not None else {}),
                   "memory_options": {"checkpoint": ckpt} if m in ("compression", "recurrent") else {}}
    return rows


def run_rows(labels: list[str], tasks: tuple[str, ...] = TASKS, episodes: int = 10, output: Path = Path("results/runs"),
             suite: str = "mikasa", workers: int | str = "auto", log=print,
             readerless_tasks: tuple[str, ...] = (), checkpoints: Path | None = None) -> list[Path]:
    """Runs the comparison rows ``labels`` with the real runner (resumable: ``resume=True``; rows do
    not depend on ``workers``). The rows that read no checkpoint (oracle, ceiling) also run
    ``readerless_tasks``, tasks no reader is trained on yet, after ``tasks``. With ``checkpoints`` (a
    folder of readers named as the shipped ones), the reader rows read those, under run names that
    end with the folder's name."""
    configs = row_configs(suite, checkpoints)
    dirs = []
    for label_ in labels:
        c = configs[label_]
        planned = tuple(tasks) + (tuple(t for t in readerless_tasks if t not in tasks) if label_ in NO_READER else ())
        name = f"comparison-{suite}-{label_}" + (f"-n{episodes}" if episodes != 10 else "")
        if checkpoints is not None and label_ not in NO_READER:
            name += f"-{Path(checkpoints).name}"
        s = run(RunConfig(suite=suite, tasks=planned, episodes=episodes, output=Path(output),
                          resume=True, workers=workers, run_name=name, **c))
        log(summary_line(label_, s))
        dirs.append(s.run_dir)
    return dirs


def summary_line(name: str, s: RunSummary) -> str:
    """One log line for a finished (or resumed) run of a stored comparison or sweep. The summary counts
    what this call ran; the rows already there are said apart, so a finished run does not read as 0/0."""
    return (f"{name}: {s.successes}/{s.counted} successes in the {s.ran} episodes run now ({s.errors} errors, "
            f"{s.infra_errors} infra; {s.already_done} already in {s.run_dir})")


def probe_rows(data: Path, suite: str = "mikasa", interfaces: tuple[str, ...] = INTERFACES,
               interventions_: tuple[str, ...] = ("none", "mask:cue", "mask:delay"),
               checkpoints: Path | None = None) -> pd.DataFrame:
    """Probe rows for every interface's shipped checkpoint (or the one in ``checkpoints``) on the
    held-out episodes under ``data``. Pixel masks are skipped for memories that read ground truth
    (``symbolic-gt``: they cannot reach it)."""
    out = []
    for m in interfaces:
        for spec in interventions_:
            if spec != "none" and m == "symbolic-gt":
                continue
            out += probe(suite, m, data, shipped_checkpoint(suite, m, checkpoints),
                         intervene=None if spec == "none" else spec)["rows"]
    return pd.DataFrame(out)


def reproduce(suite: str, labels: list[str], tasks: tuple[str, ...], episodes: int, probe_data: Path, directory: Path,
              output: Path = Path("results/runs"), mechanisms: bool = False, keep: bool = False,
              readerless_tasks: tuple[str, ...] = (), probes: bool = True, checkpoints: Path | None = None,
              log=print) -> None:
    """Runs (or resumes) the rows, probes the shipped readers on ``probe_data`` and writes the stored
    comparison under ``directory`` (with the mechanism tables when ``mechanisms``).

    ``keep=True`` runs only ``labels`` and keeps the other rows' stored runs (``runs.csv``; a row is
    told by its label, not its run name, so one re-run with ``checkpoints`` replaces the stored one):
    for a change that moves some interfaces alone, such as retrained readers. Probes and mechanism tables
    are recomputed for every interface either way; those of unchanged readers come out as stored.
    ``readerless_tasks``: tasks no reader is trained on yet, run by the oracle and ceiling rows alone
    (the report shows them apart: :func:`memarena.report.comparison.reader_split`).
    ``probes=False`` keeps the stored probe table instead of replaying the probe set: for rows that
    read no checkpoint (oracle, ceiling), whose runs cannot move a probe. ``checkpoints``: a folder of
    readers named as the shipped ones, run, probed and measured instead of them (a retrained set,
    compared in full before it replaces the shipped files: :func:`run_rows`).
    """
    from memarena.run.results import load_runs

    stored_probe = Path(directory) / "probe.csv"
    if not probes and not stored_probe.exists():  # before any episode runs
        raise FileNotFoundError(f"probes=False keeps the stored probe table, and {stored_probe} does not exist")
    dirs = run_rows(labels, tasks, episodes, output, suite, log=log, readerless_tasks=readerless_tasks,
                    checkpoints=checkpoints)
    rows = load_runs(dirs).rows
    if keep and (Path(directory) / "runs.csv").exists():
        rows = rows.assign(answer_changes=rows["info"].map(answer_changes)).drop(columns="info")
        stored, _ = load_stored(Path(directory))
        # by row label, not run name: a row re-run under another name (``checkpoints``) is still replaced
        redone = {label(r) for _, r in rows.iterrows()}
        rows = pd.concat([stored[[label(r) not in redone for _, r in stored.iterrows()]], rows], ignore_index=True)
    store(rows, probe_rows(Path(probe_data), suite, checkpoints=checkpoints) if probes else None,
          directory)
    if mechanisms:
        from memarena.reference.mechanism import measure

        for name, table in measure(Path(probe_data), suite, INTERFACES, checkpoints).items():
            table.to_csv(Path(directory) / name, index=False)
    log(f"wrote {directory}")
