"""Figures of the report: the cross-suite radar and RoboMME success by memory category.

Plot helpers take data (and an optional ``ax``/``axes``), return the matplotlib ``Figure`` and write
no files. Figures are built on :class:`matplotlib.figure.Figure` directly (no pyplot state, Agg
rendering), so they work headless. Colours are the Okabe-Ito colour-blind-safe palette; reference
rows are grey; reproduced runs are vermillion stars.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from memarena.report.layouts import headlines
from memarena.report.layouts import label as suite_label
from memarena.report.tables import Table

__all__ = ["OKABE_ITO", "radar_data", "radar", "category_data", "robomme_categories"]

OKABE_ITO = ("#0072B2", "#E69F00", "#009E73", "#CC79A7", "#000000", "#56B4E9", "#D55E00", "#F0E442")
OURS, REPRODUCED, OTHER, REFERENCE = "#0072B2", "#D55E00", "#56B4E9", "#9E9E9E"
REPRO_MARKERS = ("*", "P", "X", "D", "v")


def radar_data(board: dict[str, dict]) -> pd.DataFrame:
    """One line per (method, suite) with a headline score: method, label, suite, score, source, reference, ranked."""
    rows = []
    for suite, block in board.items():
        for e in block["entries"]:
            if e["score"] is None:
                continue
            rows.append({"method": e["method"], "label": e["label"], "suite": suite, "score": float(e["score"]),
                         "source": e["source"], "reference": e["unranked_reason"].startswith("reference"),
                         "ranked": e["ranked"], "is_ours": e["is_ours"]})
    return pd.DataFrame(rows, columns=["method", "label", "suite", "score", "source", "reference", "ranked", "is_ours"])


def _named(data: pd.DataFrame, min_suites: int) -> list[str]:
    """Methods drawn as lines: reproduced runs, the paper's own row, and methods on >= min_suites suites."""
    pub = data[data["source"] == "reported"]
    counts = pub.groupby("method")["suite"].nunique()
    names = set(counts[counts >= min_suites].index) | set(pub.loc[pub["is_ours"] & pub["ranked"], "method"])
    names -= set(pub.loc[pub["reference"], "method"])
    mean = pub[pub["method"].isin(names)].groupby("method")["score"].mean().sort_values(ascending=False)
    repro = list(dict.fromkeys(data.loc[data["source"] == "reproduced", "method"]))
    return repro + list(mean.index)


def _polar_ax(ax, figsize):
    if ax is None:
        fig = Figure(figsize=figsize, layout="constrained")
        return fig, fig.add_subplot(projection="polar")
    if getattr(ax, "name", "") != "polar":
        got = getattr(ax, "name", type(ax).__name__)
        raise ValueError(f"radar needs a polar Axes (add_subplot(projection='polar')), got {got!r}")
    return ax.figure, ax


def radar(data: pd.DataFrame, suites: list[str] | None = None, ax=None, min_suites: int = 3,
          title: str = "Headline success rate (%) per suite") -> Figure:
    """One axis per suite; every method's score as a point, drawn in score order (best on top).

    ``data`` is :func:`radar_data`. Methods on ``min_suites`` or more suites, the paper's own row and
    every reproduced run are joined by lines (broken where a method has no score); reference rows are
    grey and unranked; reproduced runs are highlighted (a hollow marker: shown but unranked, e.g. off protocol).
    """
    suites = suites or [s for s in headlines() if s in set(data["suite"])]
    fig, ax = _polar_ax(ax, (9.5, 6.2))
    angles = np.linspace(0, 2 * np.pi, len(suites), endpoint=False)
    where = {s: a for s, a in zip(suites, angles)}
    data = data[data["suite"].isin(suites)].sort_values("score")
    named = _named(data, min_suites)
    palette = iter(c for c in OKABE_ITO if c not in (REPRODUCED, "#F0E442", OTHER))
    colours, markers = {}, {}
    for i, m in enumerate(named):
        is_repro = (data.loc[data["method"] == m, "source"] == "reproduced").any()
        colours[m] = REPRODUCED if is_repro else next(palette, "#000000")
        markers[m] = REPRO_MARKERS[i % len(REPRO_MARKERS)] if is_repro else "o"
    others = data[~data["method"].isin(named)]
    ref = others[others["reference"]]
    rest = others[~others["reference"]]
    ax.scatter([where[s] for s in rest["suite"]], rest["score"], s=22, color=OTHER, alpha=0.75, zorder=2,
               edgecolors="white", linewidths=0.4, label="other published methods")
    ax.scatter([where[s] for s in ref["suite"]], ref["score"], s=30, facecolors="none", edgecolors=REFERENCE,
               linewidths=1.2, zorder=2, label="reference (oracle / human, unranked)")
    for rank, m in enumerate(reversed(named)):  # lowest first, so the best and the reproduced runs are on top
        sub = data[data["method"] == m].set_index("suite")["score"]
        r = np.array([sub.get(s, np.nan) for s in suites] + [sub.get(suites[0], np.nan)])
        theta = np.append(angles, angles[0])
        repro = colours[m] == REPRODUCED
        label = data.loc[data["method"] == m, "label"].iloc[0] + (" † reproduced" if repro else "")
        ax.plot(theta, r, color=colours[m], lw=2.6 if repro else 1.6, zorder=3 + rank, alpha=0.95)
        ranked = data[data["method"] == m].set_index("suite")["ranked"]
        if repro and not ranked.all():
            label += " (hollow: unranked)"
        face = [colours[m] if not repro or ranked.get(s, True) else "white" for s in suites]  # hollow: unranked run
        ax.scatter(theta[:-1], r[:-1], s=170 if repro else 34, marker=markers[m], c=face, zorder=4 + rank,
                   edgecolors="black" if repro else "white", linewidths=0.8, label=label)
    ax.set_xticks(angles, [suite_label(s) for s in suites], fontsize=11)
    ax.set_ylim(0, 100)
    ax.set_yticks([20, 40, 60, 80, 100], ["20", "40", "60", "80", "100"], fontsize=8, color="#555555")
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    ax.set_rlabel_position(180 / max(len(suites), 1))
    ax.tick_params(axis="x", pad=8)
    ax.grid(color="#DDDDDD")
    ax.set_title(title, fontsize=12, pad=18)
    handles, labels = ax.get_legend_handles_labels()
    order = list(range(2, len(labels)))[::-1] + [0, 1]  # named methods best first, then the point clouds
    ax.legend([handles[i] for i in order], [labels[i] for i in order], loc="upper left", bbox_to_anchor=(1.04, 1.0),
              fontsize=8.5, frameon=False)
    return fig


def category_data(table: Table, categories: tuple[str, ...] = ("Counting", "Permanence", "Reference", "Imitation"),
                  average: str = "AVG") -> pd.DataFrame:
    """Long data of a category table (e.g. ``tab:robomme``): label, kind, ranked, category, value, low, high, avg."""
    rows = []
    for r in table.rows:
        avg = r.cells.get(average)
        for c in categories:
            cell = r.cells.get(c)
            if cell is None or cell.value is None:
                continue
            e = cell.estimate
            label = r.label + (f" ({r.integration})" if r.integration and r.integration != "-" else "")
            rows.append({"label": label + (" †" if r.reproduced else ""), "kind": r.kind, "ranked": r.ranked,
                         "is_ours": r.is_ours, "category": c, "value": cell.value,
                         "low": e.low if e else np.nan, "high": e.high if e else np.nan,
                         "avg": avg.value if avg is not None and avg.value is not None else np.nan})
    return pd.DataFrame(rows, columns=["label", "kind", "ranked", "is_ours", "category", "value", "low", "high", "avg"])


def _bar_colour(kind: str, is_ours: bool, ranked: bool) -> str:
    if kind == "reproduced":
        return REPRODUCED
    if kind == "reference":
        return REFERENCE
    return OURS if is_ours and ranked else OTHER if ranked else "#B9D7EA"


def robomme_categories(data: pd.DataFrame, axes=None) -> Figure:
    """Success per memory category, one panel per category, methods sorted by their average.

    ``data`` is :func:`category_data`; ``axes`` (optional) is a sequence of one Axes per category.
    Reference rows grey, reproduced runs vermillion with their Wilson 95% interval.
    """
    categories = list(dict.fromkeys(data["category"]))
    order = data.drop_duplicates("label").sort_values(["avg", "label"], ascending=[True, False])["label"].tolist()
    if axes is None:
        fig = Figure(figsize=(3.0 * len(categories) + 2.5, 0.26 * len(order) + 1.6), layout="constrained")
        axes = fig.subplots(1, len(categories), sharey=True)
    else:
        fig = axes[0].figure
    y = {label: i for i, label in enumerate(order)}
    for ax, cat in zip(np.atleast_1d(axes), categories):
        sub = data[data["category"] == cat]
        colours = [_bar_colour(k, o, r) for k, o, r in zip(sub["kind"], sub["is_ours"], sub["ranked"])]
        ax.barh([y[label] for label in sub["label"]], sub["value"], color=colours, height=0.72,
                hatch=["//" if k == "reproduced" else "" for k in sub["kind"]], edgecolor="white", linewidth=0.3)
        rep = sub[sub["kind"] == "reproduced"]
        if len(rep):
            v, lo, hi = (rep[c].to_numpy(float) for c in ("value", "low", "high"))
            ax.errorbar(v, [y[label] for label in rep["label"]], xerr=np.vstack([v - lo, hi - v]), fmt="none",
                        ecolor="black", lw=1)
        ax.set_title(cat, fontsize=11)
        ax.set_xlim(0, 100)
        ax.grid(axis="x", color="#E5E5E5")
        ax.set_axisbelow(True)
        ax.set_xlabel("success (%)")
    first = np.atleast_1d(axes)[0]
    first.set_yticks(range(len(order)), order, fontsize=8)
    fig.suptitle("RoboMME success by memory category (methods in order of AVG; grey = reference, † = reproduced)",
                 fontsize=11)
    return fig
