"""Where each suite stands in the report, read from the suites themselves.

Every fact here is declared once, with the suite (:class:`memarena.suites.ReportLayout` on its
:class:`~memarena.suites.SuiteSpec`): its label, its order, the published tables its reproduced rows
enter, how its tasks or categories map onto their columns, and its headline column. A suite
registered by a plugin or an entry point shows up in the report by declaring a layout.
"""

from __future__ import annotations

from memarena.errors import MemarenaError
from memarena.registry import SUITES
from memarena.suites import ReportLayout

__all__ = ["PUBLISHED_ONLY", "layouts", "label", "reproduced_tables", "task_columns", "category_columns",
           "headlines", "own_table_id", "published_suites"]

#: Suites the paper reports that no simulator here runs (published data only).
PUBLISHED_ONLY = ("real-world",)


def layouts() -> dict[str, ReportLayout]:
    """Suite -> its report layout (declared with the suite, :class:`memarena.suites.ReportLayout`), in
    the report's order. Suites without a layout (e.g. plugins) still get their summary tables."""
    specs = []
    for name in SUITES.names():
        try:
            spec = SUITES.get(name)
        except MemarenaError:  # a broken plugin must not break the report of the others
            continue
        if spec.report is not None:
            specs.append(spec)
    return {s.name: s.report for s in sorted(specs, key=lambda s: (s.report.order, s.name))}


def reproduced_tables() -> dict[str, tuple[str, ...]]:
    """Which published tables a suite's reproduced rows enter (real-world has no simulator)."""
    return {suite: lay.tables for suite, lay in layouts().items() if lay.tables}


def task_columns() -> dict[str, dict[str, str]]:
    """Table -> card task name -> the published column id, for tables whose leaf columns are tasks."""
    return {table: cols for lay in layouts().values() for table, cols in lay.task_columns.items()}


def category_columns() -> dict[str, dict[str, tuple[str, ...]]]:
    """Table -> card category -> the published column ids, for tables whose leaf columns are
    categories. The metric of each column (success_rate, TSR, CSR) comes from columns.csv."""
    return {table: cols for lay in layouts().values() for table, cols in lay.category_columns.items()}


def own_table_id(suite: str) -> str:
    """The table of a suite that has no published tables (its tasks and their mean, reproduced rows only)."""
    return f"tab:{suite}"


def headlines() -> dict[str, tuple[str, str]]:
    """Suite -> the (table, column) it is ranked by (leaderboard, radar), in the report's order: the
    declared headline, or the mean over tasks of a suite's own table."""
    out = {}
    for suite, lay in layouts().items():
        if lay.headline:
            out[suite] = lay.headline
        elif not lay.tables:
            out[suite] = (own_table_id(suite), "Avg")
    return out


def label(suite: str) -> str:
    """The suite's short name in figures (its own name where no suite of that name is registered)."""
    return SUITES.get(suite).label if suite in SUITES else suite


def published_suites() -> tuple[str, ...]:
    """Suites a published row may name: those whose layout has published tables, and :data:`PUBLISHED_ONLY`."""
    return tuple(reproduced_tables()) + PUBLISHED_ONLY
