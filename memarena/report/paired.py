"""Paired comparisons: two policy columns run on the same EpisodeKeys.

A *column* is one policy configuration on one suite, identified by
:data:`memarena.run.results.COLUMN_KEYS` (suite, policy, actor, intervention, checkpoint). Two columns
are paired on the EpisodeKeys (task, episode_index, seed) that both ran and that count in both (an
infrastructure error on either side drops the pair). On those pairs the success difference
``p_A - p_B`` gets Newcombe's square-and-add interval for paired proportions (Newcombe 1998,
Statistics in Medicine 17:2635-2650, method 10: Wilson score limits of both marginals combined with
the phi correlation, continuity-corrected as in Fagerland, Lydersen & Laake, *Statistical Analysis of
Contingency Tables*, ch. 8). It is closed-form, so there is no seed to set and the numbers are
deterministic.

Pure functions: nothing is written here.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import pandas as pd

from memarena.report.stats import wilson_interval
from memarena.run.results import COLUMN_KEYS, STATUS_INFRA

__all__ = ["PairedDifference", "newcombe_paired_interval", "column_label", "paired_table", "paired_differences",
           "to_markdown"]

EPISODE_KEYS = ("task", "episode_index", "seed")
METHOD = "Newcombe (1998) square-and-add interval for paired proportions (method 10), 95%"


@dataclass(frozen=True)
class PairedDifference:
    """Success of column A minus column B on their shared episodes, as fractions in [-1, 1]."""

    suite: str
    a: str
    b: str
    scope: str  # "suite", "category" or "task"
    name: str  # the category or task name ("all" for the suite)
    n: int  # pairs
    both: int  # both succeed
    only_a: int  # A succeeds, B fails
    only_b: int  # B succeeds, A fails
    neither: int
    low: float
    high: float

    @property
    def rate_a(self) -> float:
        return (self.both + self.only_a) / self.n

    @property
    def rate_b(self) -> float:
        return (self.both + self.only_b) / self.n

    @property
    def diff(self) -> float:
        return (self.only_a - self.only_b) / self.n


def newcombe_paired_interval(both: int, only_a: int, only_b: int, neither: int,
                             z: float = 1.959963984540054) -> tuple[float, float]:
    """95% interval for ``p_A - p_B`` from a paired 2x2 table (counts of episodes).

    ``both``: A and B succeed; ``only_a``: A succeeds, B fails; ``only_b``: B succeeds, A fails.
    Returns ``(low, high)`` as fractions; ``(-1, 1)`` for an empty table.
    """
    n = both + only_a + only_b + neither
    if n == 0:
        return -1.0, 1.0
    ka, kb = both + only_a, both + only_b
    p1, p2 = ka / n, kb / n
    l1, u1 = wilson_interval(ka, n, z)
    l2, u2 = wilson_interval(kb, n, z)
    margins = ka * (n - ka) * kb * (n - kb)
    phi = 0.0
    if margins > 0:
        det = both * neither - only_a * only_b
        if det > n / 2:
            phi = (det - n / 2) / math.sqrt(margins)
        elif det < 0:
            phi = det / math.sqrt(margins)
    d = p1 - p2
    lo = d - math.sqrt(max(0.0, (p1 - l1) ** 2 + (u2 - p2) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2)))
    hi = d + math.sqrt(max(0.0, (p2 - l2) ** 2 + (u1 - p1) ** 2 - 2 * phi * (p2 - l2) * (u1 - p1)))
    return max(-1.0, lo), min(1.0, hi)


def column_label(values: dict) -> str:
    """``policy+actor``, with the model, the intervention and a short checkpoint when they are set."""
    label = f"{values['policy']}+{values['actor']}"
    if values.get("model") not in (None, ""):
        label += f" ({values['model']})"
    if values.get("intervention") not in (None, "", "none"):
        label += f" [{values['intervention']}]"
    if values.get("checkpoint_sha256"):
        label += f" @{str(values['checkpoint_sha256'])[:8]}"
    return label


def paired_table(rows: pd.DataFrame, a: dict, b: dict) -> pd.DataFrame:
    """The shared, counted episodes of columns ``a`` and ``b`` (dicts of COLUMN_KEYS values).

    One line per EpisodeKey with ``category``, ``success_a`` and ``success_b``.
    """
    def select(col: dict) -> pd.DataFrame:
        mask = pd.Series(True, index=rows.index)
        for k in COLUMN_KEYS:
            mask &= rows[k] == col[k]
        part = rows[mask & (rows["status"] != STATUS_INFRA)]
        return part[[*EPISODE_KEYS, "category", "success"]]

    left, right = select(a), select(b)
    merged = left.merge(right.drop(columns="category"), on=list(EPISODE_KEYS), suffixes=("_a", "_b"))
    merged["success_a"] = merged["success_a"].astype(bool)
    merged["success_b"] = merged["success_b"].astype(bool)
    return merged


def _difference(suite, a, b, scope, name, pairs: pd.DataFrame) -> PairedDifference:
    sa, sb = pairs["success_a"], pairs["success_b"]
    counts = (int((sa & sb).sum()), int((sa & ~sb).sum()), int((~sa & sb).sum()), int((~sa & ~sb).sum()))
    lo, hi = newcombe_paired_interval(*counts)
    return PairedDifference(suite, a, b, scope, name, len(pairs), *counts, lo, hi)


def _columns(rows: pd.DataFrame) -> list[dict]:
    if rows.empty:
        return []
    cols = rows[list(COLUMN_KEYS)].drop_duplicates().sort_values(list(COLUMN_KEYS))
    return cols.to_dict("records")


def paired_differences(rows: pd.DataFrame) -> list[PairedDifference]:
    """Every pair of columns of one suite that share at least one counted EpisodeKey.

    For each pair: the whole suite, then each category, then each task. Column order is sorted by
    the column keys, so A and B are assigned deterministically.
    """
    out: list[PairedDifference] = []
    for suite, group in rows.groupby("suite", sort=True) if not rows.empty else []:
        for a, b in itertools.combinations(_columns(group), 2):
            pairs = paired_table(group, a, b)
            if pairs.empty:
                continue
            la, lb = column_label(a), column_label(b)
            out.append(_difference(suite, la, lb, "suite", "all", pairs))
            for scope in ("category", "task"):
                for name, part in pairs.groupby(scope, sort=True):
                    out.append(_difference(suite, la, lb, scope, str(name), part))
    return out


def _pct(x: float) -> str:
    return f"{100 * x:+.1f}"


def to_markdown(diffs: list[PairedDifference]) -> str:
    """``reports/paired.md``: one table per suite and pair, by suite, category and task."""
    lines = ["# Paired comparisons\n\n", f"Difference = success of A minus success of B on the same EpisodeKeys "
             f"(percentage points). Interval: {METHOD}. Pairs with an infrastructure error on either side are "
             "dropped.\n"]
    if not diffs:
        lines.append("\nNo two policy columns share episode keys.\n")
        return "".join(lines)
    for (suite, a, b), group in itertools.groupby(diffs, key=lambda d: (d.suite, d.a, d.b)):
        lines.append(f"\n## {suite}: A = {a}, B = {b}\n\n")
        lines.append("| scope | name | pairs | A % | B % | A−B (pp) | 95% CI (pp) | A only | B only |\n")
        lines.append("|---|---|---|---|---|---|---|---|---|\n")
        for d in group:
            lines.append(f"| {d.scope} | {d.name} | {d.n} | {100 * d.rate_a:.1f} | {100 * d.rate_b:.1f} | "
                         f"{_pct(d.diff)} | [{_pct(d.low)}, {_pct(d.high)}] | {d.only_a} | {d.only_b} |\n")
    return "".join(lines)
