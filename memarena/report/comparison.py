"""The controlled comparison of memory interfaces (paper, "Controlled Comparison of Memory Interfaces"),
at small scale on a CPU: the same reference reader (architecture, data, training budget) read
through each interface, the same skill executor, the same episodes.

Table data: :func:`comparison_table` joins closed-loop run rows (``memarena run ... --actor
reference``; one row per episode) with probe results (``memarena probe``; latent accuracy on
held-out recorded episodes) into one row per (interface, task): success rate with its Wilson 95%
interval and n, probe accuracy (and with the cue masked / a span without evidence masked where
probed). Rows are labelled:

* ``oracle``: ``--actor oracle`` (the suite's privileged oracle);
* ``ceiling``: ``--actor reference --actor-option latent=true`` (the executor with the true
  latent: no checkpoint, so ``checkpoint_sha256`` is empty);
* the interface name (``native``, ``retrieval``, ``compression``, ``recurrent``, ``symbolic-gt``) for
  ``--actor reference`` with its checkpoint; ``current`` is the current-frame floor.

:func:`task_checks` applies the comparison's rule to each task (it counts where the current-frame
floor is near chance and the true-latent ceiling above the floor) and :func:`memory_score` pools
each counted task's score over the tasks that count; :func:`checks_markdown` renders both under the
table. A task's score is **first-answer success** (the episode succeeded and the executor never
changed its answer in the answer phase: the rows' ``answer_changes``, from the reference actor's
``episode_info``) where every reader's rows record their answers, else success. The ``-Long`` ids
need it: a wrong touch does not end their episodes, so success also counts retries.

The stored form lives under ``results/comparison/``: ``runs.csv`` (the run rows' key columns) and
``probe.csv`` (probe rows), written by :func:`memarena.reference.comparison.store`; :func:`load_stored`
reads them back, :func:`to_markdown` renders the table the report embeds. The long-horizon
comparison (suite ``mikasa-long``) is stored the same way under ``results/comparison-long/``, with
its mechanism measurements (:mod:`memarena.reference.mechanism`) beside it, and the late-cue one
(``mikasa-late``, read by the ``mikasa-long`` readers) under ``results/comparison-late/``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import pandas as pd

from memarena.report.escape import md_escape
from memarena.report.published import RESULTS_DIR
from memarena.report.stats import wilson_interval

COMPARISON_DIR = RESULTS_DIR / "comparison"  # the stored comparison the report embeds (short MIKASA tasks)
COMPARISON_LONG_DIR = RESULTS_DIR / "comparison-long"  # the long-horizon one (suite mikasa-long)
COMPARISON_LATE_DIR = RESULTS_DIR / "comparison-late"  # the late-cue one (suite mikasa-late, memarena's variant)


class Stored(NamedTuple):
    """A stored comparison the report renders: its section title, directory, figure name and figure title."""

    title: str
    directory: Path
    figure: str
    figure_title: str


# suite -> its stored comparison: each is its own table and figure in the report
STORED = {"mikasa": Stored("MIKASA-Robo short tasks (`mikasa`)", COMPARISON_DIR, "interfaces",
                           "Controlled comparison of memory interfaces (MIKASA-Robo, reference reader)"),
          "mikasa-long": Stored("MIKASA-Robo long-horizon tasks (`mikasa-long`)", COMPARISON_LONG_DIR, "interfaces_long",
                                "Controlled comparison of memory interfaces (MIKASA-Robo long-horizon, reference reader)"),
          "mikasa-late": Stored("MIKASA-Robo long-horizon tasks with a late cue (`mikasa-late`, memarena's variant)",
                                COMPARISON_LATE_DIR, "interfaces_late",
                                "Controlled comparison of memory interfaces (late cue, mikasa-long readers)")}
# mechanism measurements stored beside a comparison (file -> heading), rendered under its table
MECHANISMS = {"retrieval_coverage.csv": "Retrieval's uniform picks and the cue",
              "probe_decay.csv": "Probe accuracy by time since the cue ended",
              "answer_reads.csv": "Read accuracy at the decisions after the cubes are back",
              "ball_reads.csv": "InterceptMedium: the launch velocity from two frames k steps apart"}

ORDER = ("oracle", "ceiling", "native", "retrieval", "compression", "recurrent", "symbolic-gt", "symbolic", "current")
RUN_COLUMNS = ("run_id", "suite", "task", "episode_index", "seed", "policy", "actor", "checkpoint_sha256", "intervention",
               "status", "success", "steps", "termination_reason", "memory_config_hash", "protocol_hash", "answer_changes",
               "tokens_per_decision_mean")


def label(row: pd.Series) -> str:
    """The comparison row a run row belongs to (see the module docstring)."""
    if row["actor"] == "oracle":
        return "oracle"
    if row["actor"] == "reference" and not str(row.get("checkpoint_sha256", "") or ""):
        return "ceiling"
    return str(row["policy"])


NO_READER = ("oracle", "ceiling")  # the rows that read no checkpoint


def reader_split(rows: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``rows`` split by task: the rows of the tasks some reader ran on (the comparison proper), and
    those of the tasks only the oracle or the true-latent ceiling ran on (no reader trained for them
    yet). A task without a reader has no floor, so it cannot count; kept apart, it also stays out of
    the interfaces' means, which would otherwise pool the ceiling over more tasks than the readers."""
    if rows.empty:
        return rows, rows
    read = set(rows.loc[~rows.apply(label, axis=1).isin(NO_READER), "task"])
    on = rows["task"].isin(read)
    return rows[on], rows[~on]


def short_task(task: str) -> str:
    """A task id as the tables print it: without the "-VLA-v0" tail."""
    return task.replace("-VLA-v0", "")


def readerless_markdown(unread: pd.DataFrame) -> str:
    """The executor's table on the tasks no reader ran on (the second part of :func:`reader_split`),
    with the sentence that says why they do not count yet."""
    tasks = ", ".join(md_escape(short_task(t)) for t in dict.fromkeys(unread["task"]))
    return (to_markdown(comparison_table(unread)) + "\n\n"
            f"No reader was trained on {tasks}, so these tasks have no floor and do not count yet. The "
            "rows say whether the executor can succeed there when it is given the true latent.\n")


def _rate(k: int, n: int, prefix: str = "") -> dict:
    """``k`` successes of ``n`` episodes: n, successes, success and its Wilson 95% interval, each key
    behind ``prefix`` (``"first_"``: first-answer success)."""
    lo, hi = wilson_interval(k, n)
    return {f"{prefix}{key}": v for key, v in
            (("n", n), ("successes", k), ("success", k / n if n else float("nan")), ("ci_low", lo), ("ci_high", hi))}


def _pooled(g: pd.DataFrame, prefix: str = "") -> dict:
    """:func:`_rate` of the episodes pooled over the table rows ``g``, read from and keyed by the
    columns behind ``prefix``."""
    return _rate(int(g[f"{prefix}successes"].fillna(0).sum()), int(g[f"{prefix}n"].fillna(0).sum()), prefix)


def answer_changes(info: str) -> float:
    """How often the reference actor's answer changed in the answer phase (the row's ``info``, under
    ``"actor"``; :meth:`ReferenceActor.episode_info`); NaN where the row does not say."""
    try:
        value = (json.loads(info or "{}").get("actor") or {}).get("answer_changes")
    except (TypeError, ValueError, AttributeError):
        return float("nan")
    return float("nan") if value is None else float(value)


FIRST = ("first_n", "first_successes", "first_success", "first_ci_low", "first_ci_high")


def _first_answer(g: pd.DataFrame) -> dict:
    """First-answer success of the episodes ``g``: success with no change of the actor's answer in the
    answer phase (``answer_changes == 0``), so a retry after a wrong answer does not count. Only where
    every episode records its answers; NaN otherwise."""
    changes = pd.to_numeric(g["answer_changes"], errors="coerce") if "answer_changes" in g else pd.Series(float("nan"), g.index)
    if g.empty or changes.isna().any():
        return dict.fromkeys(FIRST, float("nan"))
    return _rate(int((g["success"].fillna(False).astype(bool) & (changes == 0)).sum()), len(g), "first_")


def probe_of(rows: pd.DataFrame, probe: pd.DataFrame) -> pd.DataFrame:
    """The probe rows for the (interface, task) pairs of the run ``rows``, with the accuracies kept
    only where the runs read the probed checkpoint (a probe row names it by the first 16 hex digits
    of its SHA-256): a run with another reader shows no probe accuracy of the shipped one, and
    keeps the task's chance rate."""
    if probe.empty or "checkpoint_sha256" not in probe:
        return probe.iloc[0:0]
    ok = rows.assign(interface=rows.apply(label, axis=1), sha=rows["checkpoint_sha256"].fillna("").astype(str).str[:16])
    ran = set(zip(ok["interface"], ok["task"]))
    used = set(zip(ok["interface"], ok["task"], ok["sha"]))
    pairs = list(zip(probe["memory"], probe["task"], probe["checkpoint_sha256"].fillna("").astype(str).str[:16]))
    out = probe[[(m, t) in ran for m, t, _ in pairs]].copy()
    other = [(m, t, c) not in used for m, t, c in pairs if (m, t) in ran]
    out.loc[other, [c for c in ("accuracy", "episode_accuracy", "rmse", "n_episodes", "n_reads") if c in out]] = float("nan")
    return out


def comparison_table(rows: pd.DataFrame, probe: pd.DataFrame | None = None) -> pd.DataFrame:
    """One row per (interface, task) plus a ``mean`` task per interface.

    ``rows``: run rows (``memarena.run.results.load_runs(...).rows``, whose ``info`` gives
    ``answer_changes``, or :func:`load_stored`), only
    ``status == "ok"`` rows count (infrastructure errors and crashes are excluded, as in reports).
    ``probe``: probe rows with ``memory``, ``task``, ``intervention``, ``accuracy``, ``chance``,
    ``n_episodes`` (``intervention == "none"`` gives ``probe_accuracy``; ``mask:cue`` and ``mask:delay``
    give ``probe_mask_cue`` / ``probe_mask_delay``).

    Columns: interface, task, n, successes, success, ci_low, ci_high, first_n, first_successes,
    first_success, first_ci_low, first_ci_high (first-answer success, :func:`_first_answer`; NaN where
    the rows do not record the actor's answers), probe_accuracy, probe_chance, probe_n, probe_mask_cue,
    probe_mask_delay.
    """
    ok = rows[rows["status"] == "ok"].copy() if "status" in rows else rows.copy()
    ok = ok[ok["intervention"].fillna("none") == "none"] if "intervention" in ok else ok
    ok["interface"] = ok.apply(label, axis=1)
    if "answer_changes" not in ok and "info" in ok:  # run rows (load_runs) carry it in info; stored rows as a column
        ok["answer_changes"] = ok["info"].map(answer_changes)
    out = []
    for (iface, task), g in ok.groupby(["interface", "task"]):
        out.append({"interface": iface, "task": short_task(task), **_rate(int(g["success"].fillna(False).astype(bool).sum()), len(g)),
                    **_first_answer(g)})
    table = pd.DataFrame(out, columns=["interface", "task", "n", "successes", "success", "ci_low", "ci_high", *FIRST])
    if probe is not None and len(probe):
        p = probe.copy()
        p["task"] = p["task"].map(short_task)
        p["intervention"] = p["intervention"].fillna("none")
        if "rmse" not in p:
            p["rmse"] = float("nan")
        for name, col in (("none", "probe_accuracy"), ("mask:cue", "probe_mask_cue"), ("mask:delay", "probe_mask_delay")):
            sel = p[p["intervention"] == name].rename(columns={"memory": "interface", "accuracy": col})
            cols = ["interface", "task", col] + (["chance", "n_episodes", "rmse"] if name == "none" else [])
            sel = sel[cols].rename(columns={"chance": "probe_chance", "n_episodes": "probe_n", "rmse": "probe_rmse"})
            table = table.merge(sel, on=["interface", "task"], how="outer")
    for col in ("probe_accuracy", "probe_chance", "probe_n", "probe_rmse", "probe_mask_cue", "probe_mask_delay"):
        if col not in table:
            table[col] = float("nan")
    # per-interface mean over tasks (success pooled over episodes, probe averaged over tasks)
    means = []
    for iface, g in table.groupby("interface"):
        first = g[g["first_n"].notna()]
        first = _pooled(first, "first_") if len(first) else dict.fromkeys(FIRST, float("nan"))
        means.append({"interface": iface, "task": "mean", **_pooled(g), **first, "probe_accuracy": g["probe_accuracy"].mean(),
                      "probe_chance": g["probe_chance"].mean(), "probe_n": g["probe_n"].sum(min_count=1),
                      "probe_mask_cue": g["probe_mask_cue"].mean(), "probe_mask_delay": g["probe_mask_delay"].mean()})
    table = pd.concat([table, pd.DataFrame(means)], ignore_index=True)
    rank = {name: i for i, name in enumerate(ORDER)}
    table["_r"] = table["interface"].map(lambda x: rank.get(x, len(ORDER)))
    table["_t"] = table["task"].map(lambda x: (1, x) if x == "mean" else (0, x))
    return table.sort_values(["_r", "interface", "_t"]).drop(columns=["_r", "_t"]).reset_index(drop=True)


def _pct(x) -> str:
    return "–" if pd.isna(x) else f"{100 * x:.0f}"


def _cell(r) -> str:
    """``success% [lo, hi] (n=..)`` of one table row."""
    return f"{_pct(r['success'])} [{_pct(r['ci_low'])}, {_pct(r['ci_high'])}] (n={int(r['n'])})"


FLOOR, CEILING = "current", "ceiling"  # the rows that decide whether a task counts (see task_checks)


def task_checks(table: pd.DataFrame) -> pd.DataFrame:
    """Which tasks count for the memory score: those where memory is needed and the executor can succeed.

    * **needed**: the current-frame floor's Wilson 95% interval reaches down to the latent's chance
      rate (``ci_low <= chance``; the probe's ``chance``). A continuous latent has no chance rate of
      success, and this check is not made for it.
    * **feasible**: the true-latent ceiling's interval lies wholly above the floor's
      (ceiling ``ci_low`` > floor ``ci_high``): knowing the latent must raise the executor's success.

    Both checks, and the memory score, use the task's **score**: first-answer success
    (:func:`_first_answer`) where every interface's rows record the actor's answers, else success. On
    a task where a wrong touch does not end the episode (the ``-Long`` ids) success also counts
    retries, which a reader that knows nothing reaches by trying cubes in turn; first-answer success
    does not.

    One row per task with both a floor and a ceiling row: task, score (``"first answer"`` or
    ``"success"``), chance, floor, ceiling (the table's rows, in the score), needed, feasible, counts
    and ``why`` (the failed checks, in words; empty when it counts).
    """
    per = table[table["task"] != "mean"]
    out = []
    for task in dict.fromkeys(per["task"]):
        t = per[per["task"] == task].set_index("interface")
        if FLOOR not in t.index or CEILING not in t.index or not t.loc[FLOOR, "n"] or not t.loc[CEILING, "n"]:
            continue
        floor, ceiling = t.loc[FLOOR], t.loc[CEILING]
        readers = t[(t["n"] > 0) & (t.index != "oracle")]  # the privileged oracle has no answers to record
        first = bool(readers["first_n"].notna().all())
        score, p = ("first answer", "first_") if first else ("success", "")
        if first:  # the checks below read success, ci_low, ci_high, n: those of the score
            floor, ceiling = (pd.Series({k: r[p + k] for k in ("n", "success", "ci_low", "ci_high")}) for r in (floor, ceiling))
        categorical = t["probe_rmse"].isna().all()  # a continuous latent's probe reports an rmse
        chance = t["probe_chance"].dropna().iloc[0] if categorical and t["probe_chance"].notna().any() else float("nan")
        needed = bool(pd.isna(chance) or floor["ci_low"] <= chance)
        feasible = bool(ceiling["ci_low"] > floor["ci_high"])
        why = []
        if not needed:
            why.append(f"the current-frame floor {_cell(floor)} lies above chance ({_pct(chance)}): "
                       "part of the task is solved without memory")
        if not feasible:
            why.append(f"the true-latent ceiling {_cell(ceiling)} is not above the floor {_cell(floor)}: "
                       "at this n, knowing the latent does not measurably raise the executor's success")
        out.append({"task": task, "score": score, "chance": chance, "floor": _cell(floor), "ceiling": _cell(ceiling),
                    "needed": needed, "feasible": feasible, "counts": needed and feasible, "why": "; ".join(why)})
    return pd.DataFrame(out, columns=["task", "score", "chance", "floor", "ceiling", "needed", "feasible", "counts", "why"])


def memory_score(table: pd.DataFrame, checks: pd.DataFrame) -> pd.DataFrame:
    """Per interface, each counted task's score (:func:`task_checks`) pooled over the tasks that count,
    with its Wilson interval, and the probe accuracy averaged over them: columns interface, n,
    successes, success, ci_low, ci_high, probe_accuracy (empty when no task counts). An interface with
    no scored episode (the oracle, which records no answers, on tasks scored on first answers) has no row."""
    counted = checks[checks["counts"]] if len(checks) else pd.DataFrame(columns=["task", "score"])
    first = set(counted.loc[counted["score"] == "first answer", "task"])
    per = table[table["task"].isin(set(counted["task"]))].copy()
    on_first = per["task"].isin(first)
    per.loc[on_first, ["n", "successes"]] = per.loc[on_first, ["first_n", "first_successes"]].to_numpy()
    out = []
    for iface, g in per.groupby("interface", sort=False):
        pooled = _pooled(g)
        if pooled["n"]:  # the oracle records no answers: it has no first-answer score to pool
            out.append({"interface": iface, **pooled, "probe_accuracy": g["probe_accuracy"].mean()})
    return pd.DataFrame(out, columns=["interface", "n", "successes", "success", "ci_low", "ci_high", "probe_accuracy"])


def checks_markdown(table: pd.DataFrame) -> str:
    """The tasks-that-count table and the memory score over them (empty without floor and ceiling rows)."""
    checks = task_checks(table)
    if checks.empty:
        return ""
    lines = ["| task | score | chance | floor (current) | ceiling (true latent) | counts | why not |",
             "|---|---|---|---|---|---|---|"]
    for r in checks.itertuples():
        lines.append(f"| {md_escape(r.task)} | {r.score} | {_pct(r.chance)} | {r.floor} | {r.ceiling} | "
                     f"{'yes' if r.counts else 'no'} | {md_escape(r.why)} |")
    lines += ["", "A task counts where memory is needed (the floor's Wilson interval reaches down to chance) and the "
              "executor can succeed (the ceiling's interval lies above the floor's). Score: first-answer success "
              "(succeeded without the executor ever changing its answer, so retries do not count) where the rows "
              "record the actor's answers, else success."]
    score = memory_score(table, checks)
    counted = ", ".join(md_escape(t) for t in checks.loc[checks["counts"], "task"])
    if score.empty:
        lines += ["", "No task counts, so there is no memory score."]
        return "\n".join(lines)
    names = {"first answer": "first-answer success", "success": "success"}
    scores = " and ".join(names[x] for x in sorted(set(checks.loc[checks["counts"], "score"])))
    lines += ["", f"Memory score ({scores} pooled over {counted}):", "", "| interface | score | probe |", "|---|---|---|"]
    for r in score.to_dict("records"):
        lines.append(f"| {md_escape(r['interface'])} | {_cell(r) if r['n'] else '–'} | {_pct(r['probe_accuracy'])} |")
    return "\n".join(lines)


def to_markdown(table: pd.DataFrame) -> str:
    """Interfaces as rows, tasks as columns: ``success% [lo, hi] (n) · probe%`` per cell."""
    tasks = [t for t in dict.fromkeys(table["task"]) if t != "mean"] + ["mean"]
    lines = ["| interface | " + " | ".join(md_escape(t) for t in tasks) + " |", "|---|" + "---|" * len(tasks)]
    for iface in dict.fromkeys(table["interface"]):
        cells = []
        for t in tasks:
            r = table[(table["interface"] == iface) & (table["task"] == t)]
            if r.empty:
                cells.append("")
                continue
            r = r.iloc[0]
            s = "–" if pd.isna(r["n"]) or not r["n"] else _cell(r)
            first = "" if pd.isna(r["first_n"]) or not r["first_n"] else f" · first answer {_pct(r['first_success'])}"
            probe = "" if pd.isna(r["probe_accuracy"]) else f" · probe {_pct(r['probe_accuracy'])}"
            cells.append(s + first + probe)
        lines.append(f"| {md_escape(iface)} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Cells: closed-loop success % [Wilson 95%] (episodes) · first-answer success % (where the rows record "
                 "the actor's answers) · latent probe accuracy % on held-out recorded episodes.")
    return "\n".join(lines)


def interventions_markdown(table: pd.DataFrame) -> str:
    """Probe accuracy without / with the cue masked / with the evidence-free delay masked, per task
    (interfaces probed with a mask only; empty when none was)."""
    t = table[(table["task"] != "mean") & table["probe_mask_cue"].notna()]
    if t.empty:
        return ""
    tasks = list(dict.fromkeys(t["task"]))

    lines = ["| interface | " + " | ".join(f"{md_escape(task)} none / cue / delay" for task in tasks) + " |",
             "|---|" + "---|" * len(tasks)]
    for iface in dict.fromkeys(t["interface"]):
        cells = []
        for task in tasks:
            r = t[(t["interface"] == iface) & (t["task"] == task)]
            cells.append("" if r.empty else " / ".join(_pct(r.iloc[0][c]) for c in ("probe_accuracy", "probe_mask_cue", "probe_mask_delay")))
        lines.append(f"| {md_escape(iface)} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Probe accuracy % on the held-out episodes: as recorded / the cue frames grayed / the empty delay grayed "
                 "(decisions whose own frame is grayed are left out).")
    return "\n".join(lines)


def load_stored(directory: Path = COMPARISON_DIR) -> tuple[pd.DataFrame, pd.DataFrame]:
    directory = Path(directory)
    rows = pd.read_csv(directory / "runs.csv", keep_default_na=False, dtype={"checkpoint_sha256": str})
    rows["success"] = rows["success"].astype(str).str.lower().isin(("true", "1"))
    if "answer_changes" in rows:
        rows["answer_changes"] = pd.to_numeric(rows["answer_changes"], errors="coerce")
    probe = pd.read_csv(directory / "probe.csv") if (directory / "probe.csv").exists() else pd.DataFrame()
    return rows, probe
