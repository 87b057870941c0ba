"""The retrieval budget table: where ``K`` uniform picks catch up with native's window, and what it costs.

One row per (task, interface, K) on the tasks where 8 picks lose evidence: the share of
memory-dependent decisions whose picks hold every piece of evidence (``coverage.csv``, measured on
held-out recordings), closed-loop first-answer success and success with Wilson 95% intervals, and the
backbone tokens per decision (the rows' ``tokens_per_decision_mean``). ``K = 8`` and native come from
the stored comparisons (:data:`memarena.report.comparison.STORED`), K = 16 and 32 from the sweep's own
rows (``results/retrieval-budget/runs.csv``, written by :mod:`memarena.reference.budget`). Native's
window holds every sample of these episodes (T_w = 60 s, longer than any of them), so its coverage is
all of the evidence by construction.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from memarena.report.escape import md_escape
from memarena.report.published import RESULTS_DIR

BUDGET_DIR = RESULTS_DIR / "retrieval-budget"
KS = (8, 16, 32)  # the budgets swept, uniform picks per decision


def load_sweep(directory: Path = BUDGET_DIR) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``(coverage, rows)`` as stored; both empty where nothing is stored."""
    directory = Path(directory)
    if not (directory / "coverage.csv").exists():
        return pd.DataFrame(), pd.DataFrame()
    from memarena.report.comparison import load_stored

    cover = pd.read_csv(directory / "coverage.csv")
    if not (directory / "runs.csv").exists():
        return cover, pd.DataFrame()
    rows = load_stored(directory)[0]  # the stored comparisons' form, read as they are
    rows["tokens_per_decision_mean"] = pd.to_numeric(rows["tokens_per_decision_mean"], errors="coerce")
    return cover, rows


def budget_table(cover: pd.DataFrame, sweep: pd.DataFrame, compared: pd.DataFrame) -> pd.DataFrame:
    """Rows: task, interface, k, coverage, decisions, n, success (+ Wilson), first-answer success (+
    Wilson), tokens. ``compared``: the stored comparisons' rows (native and retrieval at K = 8 are read
    from there); ``sweep``: the rows of K other than 8, with a ``k`` column."""
    from memarena.report.comparison import _first_answer, _rate, label

    if cover.empty:
        return pd.DataFrame()
    compared = compared.assign(interface=compared.apply(label, axis=1)) if len(compared) else compared
    out = []
    for task in dict.fromkeys(cover["task"]):
        c = cover[cover["task"] == task].set_index("k")
        runs = [("native", None, compared[(compared["interface"] == "native") & (compared["task"] == task)]
                 if len(compared) else compared)]
        for k in sorted(c.index):
            if k == 8:
                g = compared[(compared["interface"] == "retrieval") & (compared["task"] == task)] if len(compared) else compared
            else:
                g = sweep[(sweep["k"] == k) & (sweep["task"] == task)] if len(sweep) else sweep
            runs.append(("retrieval", int(k), g))
        for iface, k, g in runs:
            g = g[g["status"] == "ok"] if len(g) else g
            n = len(g)
            closed = (_rate(int(g["success"].fillna(False).astype(bool).sum()), n) | _first_answer(g)) if n else {}
            tokens = pd.to_numeric(g["tokens_per_decision_mean"], errors="coerce").mean() \
                if n and "tokens_per_decision_mean" in g else float("nan")
            out.append({"task": task, "interface": iface, "k": k,
                        "coverage": 1.0 if k is None else float(c.loc[k, "covered"]),
                        "decisions": int(c.iloc[0]["decisions"]), "n": n, **closed, "tokens": tokens})
    table = pd.DataFrame(out)
    table["k"] = table["k"].astype("Int64")  # native's window has no K
    return table


def _pct(x) -> str:
    return "–" if pd.isna(x) else f"{100 * x:.0f}"


def _share(x: float) -> str:
    """A coverage in %: whole numbers, but never "100" for a share below 1."""
    whole = f"{100 * x:.0f}"
    return f"{100 * x:.1f}" if whole == "100" and x < 1 else whole


def budget_markdown(table: pd.DataFrame) -> str:
    """The table as Markdown, with the sentence that says what each column is."""
    if table.empty:
        return ""
    lines = ["| task | interface | picks | evidence held | first-answer success | success | tokens / decision |",
             "|---|---|---|---|---|---|---|"]
    for r in table.to_dict("records"):
        picks = "window (every sample)" if pd.isna(r["k"]) else f"K = {int(r['k'])}"
        if r["n"]:
            first = "–" if pd.isna(r.get("first_n")) else \
                f"{_pct(r['first_success'])} [{_pct(r['first_ci_low'])}, {_pct(r['first_ci_high'])}] (n={r['n']})"
            success = f"{_pct(r['success'])} [{_pct(r['ci_low'])}, {_pct(r['ci_high'])}]"
        else:
            first = success = "not run"
        tokens = "–" if pd.isna(r["tokens"]) else f"{r['tokens']:.0f}"
        short = r["task"].replace("-VLA-v0", "")
        lines.append(f"| {md_escape(short)} | {r['interface']} | {picks} | {_share(r['coverage'])}% of {r['decisions']} | "
                     f"{first} | {success} | {tokens} |")
    lines += ["", "Evidence held: the share of memory-dependent decisions of the held-out recorded episodes at which "
              "the memory holds a frame of every piece of evidence (retrieval: its K uniform picks; native: its "
              "window, which holds every sample of these episodes). Success: closed loop, Wilson 95% intervals; "
              "the retrieval reader was trained through 8 picks and reads K. Tokens: the rows' mean backbone "
              "tokens per decision."]
    return "\n".join(lines)
