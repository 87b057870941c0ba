"""The paper's published result tables as data: loader, schema validator and average recomputation.

The numbers live in ``results/published/<suite>.csv`` in long format (one row per printed cell:
table, method, column), and ``results/published/columns.csv`` describes each table's columns: their
order and groups, which are averages, and the aggregation rule the paper states for them. The schema
is documented in ``results/published/README.md``.

Everything here is a pure function of the data: nothing is written and nothing is "fixed". A printed
average that its own parts do not reproduce is reported as a :class:`Disagreement`, with the rule
and the tolerance that were applied.

Tolerance. A printed number with ``d`` decimals stands for an interval of half a unit of its last
digit, ``0.5 * 10**-d``. A recomputed average inherits the rounding of its parts, at most the
weighted mean of their half-units (zero for parts the data marks exact, e.g. integer percentages of
100 seeds). A printed average disagrees with its recomputation when
``|printed - recomputed| > 0.5 * 10**-d_printed + sum_i w_i * h_i / sum_i w_i + 1e-9``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from memarena.report.layouts import published_suites

__all__ = [
    "REQUIRED_COLUMNS",
    "COLUMN_KINDS",
    "Check",
    "Disagreement",
    "default_path",
    "load_published",
    "load_columns",
    "validate",
    "audit_averages",
    "recompute_averages",
]

COLUMN_KINDS = ("task", "category", "average", "total")
UNITS = ("percent",)
COLUMNS_FILE = "columns.csv"
#: ``results/`` of the source checkout: published baselines and the stored comparison (data, not code).
RESULTS_DIR = Path(__file__).resolve().parents[2] / "results"

REQUIRED_COLUMNS = (
    "suite", "table", "method", "group", "memory_family", "reference_only", "column", "column_kind",
    "value", "unit", "citation", "note", "order",
)
#: All columns the shipped CSVs carry, in file order (the required ones plus layout and provenance).
DATA_COLUMNS = (
    "suite", "table", "order", "method", "method_printed", "integration", "group", "memory_family",
    "family_source", "reference_only", "ranked", "is_ours", "column", "column_group", "column_kind",
    "metric", "value", "printed", "decimals", "unit", "emphasis", "n_success", "n_trials", "citation",
    "note",
)
BOOL_COLUMNS = ("reference_only", "ranked", "is_ours")
INT_COLUMNS = ("order", "decimals", "n_success", "n_trials")
FLOAT_COLUMNS = ("value",)

_EPS = 1e-9


def default_path() -> Path:
    """``results/published`` of the source checkout this module belongs to."""
    return RESULTS_DIR / "published"


# --------------------------------------------------------------------------------------------- load

def _read_csv(path: Path) -> pd.DataFrame:
    return pd.read_csv(path, dtype=str, keep_default_na=False, na_filter=False)


def _to_bool(series: pd.Series) -> pd.Series:
    mapping = {"True": True, "False": False, "true": True, "false": False}
    if series.isin(list(mapping)).all():
        return series.map(mapping).astype(bool)
    return series  # left as text: validate() reports it


def _to_number(series: pd.Series, kind: str) -> pd.Series:
    stripped = series.str.strip()
    num = pd.to_numeric(stripped.where(stripped != "", None), errors="coerce")
    if (num.isna() & (stripped != "")).any():
        return series  # unparsable text somewhere: leave as is, validate() reports it
    if kind == "int":
        if (num.dropna() % 1 != 0).any():
            return series
        return num.astype("Int64")
    return num.astype(float)


def _coerce(df: pd.DataFrame) -> pd.DataFrame:
    df = df.copy()
    for c in BOOL_COLUMNS:
        if c in df:
            df[c] = _to_bool(df[c])
    for c in INT_COLUMNS:
        if c in df:
            df[c] = _to_number(df[c], "int")
    for c in FLOAT_COLUMNS:
        if c in df:
            df[c] = _to_number(df[c], "float")
    return df


def load_published(path: str | Path | None = None) -> pd.DataFrame:
    """All published cells as one long DataFrame.

    ``path`` is the ``results/published`` directory (default: the one in this checkout) or a single
    suite CSV. ``columns.csv`` is not part of the result (see :func:`load_columns`). Booleans,
    integers and ``value`` are converted when every entry parses; otherwise the column is left as
    text so that :func:`validate` can report it. A cell printed as "--" has ``value`` NaN.
    """
    p = Path(path) if path is not None else default_path()
    files = [p] if p.is_file() else sorted(f for f in p.glob("*.csv") if f.name != COLUMNS_FILE)
    if not files:
        raise FileNotFoundError(f"no published CSVs found at {p}")
    df = pd.concat([_read_csv(f) for f in files], ignore_index=True)
    return _coerce(df)


def load_columns(path: str | Path | None = None) -> pd.DataFrame:
    """The column descriptions: order, groups, kinds and aggregation rules per table."""
    p = Path(path) if path is not None else default_path()
    if p.is_dir():
        p = p / COLUMNS_FILE
    cols = _read_csv(p)
    cols["col_order"] = pd.to_numeric(cols["col_order"]).astype(int)
    cols["weight"] = pd.to_numeric(cols["weight"].where(cols["weight"] != "", None), errors="coerce")
    for c in ("rule_stated", "exact"):
        cols[c] = cols[c].map({"True": True, "False": False, "": False}).astype(bool)
    return cols


# ----------------------------------------------------------------------------------------- validate

def _rows(df: pd.DataFrame, mask, limit: int = 5) -> str:
    idx = list(df.index[np.asarray(mask, dtype=bool)])
    shown = ", ".join(str(i) for i in idx[:limit])
    return shown + (f" (+{len(idx) - limit} more)" if len(idx) > limit else "")


def validate(df: pd.DataFrame, columns: pd.DataFrame | None = None) -> list[str]:
    """Schema problems of a published-results frame; an empty list means it is valid.

    Checks required columns, types, value in [0, 100] (or missing with a note), known suites and
    column kinds, unique (table, method, column), boolean reference flags, successes/trials
    consistency and, when ``columns`` is given, that every cell's (table, column) is described there.
    """
    problems: list[str] = []
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        return [f"missing required columns: {', '.join(missing)}"]
    if df.empty:
        return ["no rows"]

    for c in REQUIRED_COLUMNS:
        if c in ("value",):
            continue
        if df[c].isna().any():
            problems.append(f"column {c!r} has null entries at rows {_rows(df, df[c].isna())}")

    known = published_suites()
    bad = ~df["suite"].isin(known)
    if bad.any():
        problems.append(f"unknown suite {sorted(set(df.loc[bad, 'suite']))} at rows {_rows(df, bad)}; "
                        f"known: {', '.join(known)}")
    bad = ~df["column_kind"].isin(COLUMN_KINDS)
    if bad.any():
        problems.append(f"unknown column_kind {sorted(set(df.loc[bad, 'column_kind']))} at rows {_rows(df, bad)}")
    bad = ~df["unit"].isin(UNITS)
    if bad.any():
        problems.append(f"unknown unit {sorted(set(df.loc[bad, 'unit']))} at rows {_rows(df, bad)}")
    bad = ~df["table"].astype(str).str.match(r"^tab:[A-Za-z0-9_-]+$")
    if bad.any():
        problems.append(f"table must be a tex label 'tab:...' at rows {_rows(df, bad)}")
    for c in ("method", "column"):
        bad = df[c].astype(str).str.strip() == ""
        if bad.any():
            problems.append(f"empty {c} at rows {_rows(df, bad)}")

    for c in BOOL_COLUMNS:
        if c in df.columns and df[c].dtype != bool:
            problems.append(f"column {c!r} must be boolean True/False, found {sorted(set(map(str, df[c])))[:5]}")

    if not pd.api.types.is_integer_dtype(df["order"]):
        problems.append("column 'order' must be integer")
    elif (df["order"].isna() | (df["order"] < 1)).any():
        problems.append(f"column 'order' must be a positive integer at rows {_rows(df, df['order'].isna() | (df['order'] < 1))}")

    if not pd.api.types.is_float_dtype(df["value"]):
        problems.append("column 'value' must be numeric (empty for a cell printed as --)")
    else:
        v = df["value"]
        out = v.notna() & ((v < 0) | (v > 100))
        if out.any():
            problems.append(f"value outside [0, 100] at rows {_rows(df, out)}")
        nan = v.isna()
        unexplained = nan & ~df["note"].astype(str).str.contains("--")
        if unexplained.any():
            problems.append(f"missing value without a note at rows {_rows(df, unexplained)}")
        if "printed" in df.columns:
            printed_num = pd.to_numeric(df["printed"].where(~df["printed"].astype(str).str.contains("/")),
                                        errors="coerce")
            mism = printed_num.notna() & v.notna() & ((printed_num - v).abs() > _EPS)
            if mism.any():
                problems.append(f"value differs from printed text at rows {_rows(df, mism)}")
            gap = nan != (df["printed"].astype(str) == "--")
            if gap.any():
                problems.append(f"value is empty exactly when printed is '--'; violated at rows {_rows(df, gap)}")

    for c in ("n_success", "n_trials", "decimals"):
        if c in df.columns and not pd.api.types.is_integer_dtype(df[c]):
            problems.append(f"column {c!r} must be integer or empty")
    if {"n_success", "n_trials"} <= set(df.columns) and pd.api.types.is_integer_dtype(df["n_success"]) \
            and pd.api.types.is_integer_dtype(df["n_trials"]) and pd.api.types.is_float_dtype(df["value"]):
        has = df["n_trials"].notna()
        if (has != df["n_success"].notna()).any():
            problems.append("n_success and n_trials must be given together")
        else:
            s, t = df.loc[has, "n_success"].astype(float), df.loc[has, "n_trials"].astype(float)
            bad_frac = (s < 0) | (t <= 0) | (s > t)
            if bad_frac.any():
                problems.append(f"successes/trials out of range at rows {_rows(df.loc[has], bad_frac)}")

    key = ["table", "method", "column"]
    dup = df.duplicated(key, keep=False)
    if dup.any():
        problems.append(f"duplicate (table, method, column) at rows {_rows(df, dup)}")

    # one table belongs to one suite, and one row position to one method
    per_table = df.groupby("table")["suite"].nunique()
    for t in per_table[per_table > 1].index:
        problems.append(f"table {t} spans several suites")
    per_order = df.groupby(["table", "order"])["method"].nunique()
    for (t, o) in per_order[per_order > 1].index:
        problems.append(f"table {t} row {o} holds several methods")

    if columns is not None:
        known = set(zip(columns["table"], columns["column"]))
        unknown = [(t, c) for t, c in zip(df["table"], df["column"]) if (t, c) not in known]
        if unknown:
            problems.append(f"cells whose (table, column) is not described in columns.csv: {sorted(set(unknown))[:5]}")
        kinds = dict(zip(zip(columns["table"], columns["column"]), columns["column_kind"]))
        wrong = [(t, c) for t, c, k in zip(df["table"], df["column"], df["column_kind"])
                 if (t, c) in kinds and kinds[(t, c)] != k]
        if wrong:
            problems.append(f"column_kind differs from columns.csv for {sorted(set(wrong))[:5]}")
    return problems


# ---------------------------------------------------------------------------------------- recompute

@dataclass(frozen=True)
class Check:
    """One recomputation of a printed aggregate from its printed parts."""

    method: str
    suite: str
    table: str
    column: str
    printed: float
    recomputed: float | None
    rule: str
    tolerance: float
    status: str  # "agree" | "disagree" | "unverifiable"
    detail: str = ""

    @property
    def diff(self) -> float | None:
        return None if self.recomputed is None else self.printed - self.recomputed


@dataclass(frozen=True)
class Disagreement:
    """A printed average that its printed parts do not reproduce within rounding."""

    method: str
    suite: str
    table: str
    column: str
    printed: float
    recomputed: float
    rule: str
    tolerance: float = float("nan")
    detail: str = ""

    @property
    def diff(self) -> float:
        return self.printed - self.recomputed


def _half_unit(decimals) -> float:
    return 0.5 * 10.0 ** (-int(decimals))


def _decimals(row) -> int:
    d = row.get("decimals")
    if d is None or pd.isna(d):
        s = str(row.get("printed", ""))
        return len(s.split(".")[1]) if "." in s else 0
    return int(d)


def _cells(df: pd.DataFrame) -> dict:
    return {(r["table"], r["method"], r["column"]): r for r in df.to_dict("records")}


def _aggregate(parts, rule: str):
    """parts: list of (value, weight, half_unit). Returns (recomputed, propagated half-unit)."""
    w = np.array([p[1] for p in parts], dtype=float)
    v = np.array([p[0] for p in parts], dtype=float)
    h = np.array([p[2] for p in parts], dtype=float)
    if rule == "mean":
        w = np.ones_like(w)
    return float((w * v).sum() / w.sum()), float((w * h).sum() / w.sum())


def _check(rec, recomputed, prop, rule, detail="") -> Check:
    printed = float(rec["value"])
    tol = _half_unit(_decimals(rec)) + prop + _EPS
    status = "agree" if abs(printed - recomputed) <= tol else "disagree"
    return Check(rec["method"], rec["suite"], rec["table"], rec["column"], printed, recomputed, rule, tol,
                 status, detail)


def _unverifiable(rec, rule, detail) -> Check:
    return Check(rec["method"], rec["suite"], rec["table"], rec["column"], float(rec["value"]), None, rule,
                 float("nan"), "unverifiable", detail)


def _rule_checks(df: pd.DataFrame, columns: pd.DataFrame) -> list[Check]:
    cells = _cells(df)
    cinfo = {(r["table"], r["column"]): r for r in columns.to_dict("records")}
    out: list[Check] = []
    aggs = columns[columns["aggregation"] != ""]
    for spec in aggs.to_dict("records"):
        table, column, agg = spec["table"], spec["column"], spec["aggregation"]
        parts_table = spec["parts_table"] or table
        part_names = [p for p in spec["parts"].split(";") if p]
        rule = f"{agg}({', '.join(part_names) if part_names else 'successes/trials'})"
        if parts_table != table:
            rule += f" from {parts_table}"
        rule += f": {spec['rule']}"
        rows = df[(df["table"] == table) & (df["column"] == column) & df["value"].notna()]
        for rec in rows.to_dict("records"):
            m = rec["method"]
            if agg == "fraction":
                if pd.isna(rec.get("n_trials")):
                    out.append(_unverifiable(rec, rule, "no successes/trials given"))
                    continue
                out.append(_check(rec, 100.0 * int(rec["n_success"]) / int(rec["n_trials"]), 0.0, rule))
                continue
            parts, missing = [], []
            for p in part_names:
                prec = cells.get((parts_table, m, p))
                pinfo = cinfo.get((parts_table, p), {})
                if prec is None or pd.isna(prec["value"]):
                    missing.append(p)
                    continue
                h = 0.0 if pinfo.get("exact") else _half_unit(_decimals(prec))
                w = pinfo.get("weight")
                parts.append((float(prec["value"]), 1.0 if w is None or pd.isna(w) else float(w), h,
                              prec))
            if missing:
                out.append(_unverifiable(rec, rule, f"parts not printed: {', '.join(missing)}"))
                continue
            if agg in ("mean", "weighted_mean"):
                val, prop = _aggregate([p[:3] for p in parts], agg)
                out.append(_check(rec, val, prop, rule))
            elif agg == "fraction_sum":
                s = sum(int(p[3]["n_success"]) for p in parts)
                t = sum(int(p[3]["n_trials"]) for p in parts)
                detail = f"{s}/{t}"
                if (int(rec["n_success"]), int(rec["n_trials"])) != (s, t):
                    out.append(Check(m, rec["suite"], table, column, float(rec["value"]), 100.0 * s / t, rule,
                                     0.0, "disagree", f"printed {rec['n_success']}/{rec['n_trials']}, parts sum to {detail}"))
                else:
                    out.append(_check(rec, 100.0 * s / t, 0.0, rule, detail))
            elif agg == "range":
                lo = min(p[0] - p[2] for p in parts)
                hi = max(p[0] + p[2] for p in parts)
                out.append(_range_check(rec, lo, hi, rule))
            else:
                out.append(_unverifiable(rec, rule, f"unknown aggregation {agg!r}"))
    return out


def _range_check(rec, lo, hi, rule) -> Check:
    printed = float(rec["value"])
    h = _half_unit(_decimals(rec))
    ok = lo - h - _EPS <= printed <= hi + h + _EPS
    nearest = min(max(printed, lo), hi)
    return Check(rec["method"], rec["suite"], rec["table"], rec["column"], printed, nearest, rule, h,
                 "agree" if ok else "disagree", f"admissible interval [{lo:g}, {hi:g}]")


#: Task counts printed in the paper (app:liberoplus-detail, tab:liberoplus-breakdown).
LIBERO_PLUS_TASKS = 10030
LIBERO_PLUS_UNLABELLED = 121  # tasks without a difficulty label, omitted from the difficulty panel


def _cross_checks(df: pd.DataFrame, columns: pd.DataFrame) -> list[Check]:
    """Aggregates whose parts are printed in another table."""
    cells = _cells(df)
    out: list[Check] = []

    def get(t, m, c):
        r = cells.get((t, m, c))
        return None if r is None or pd.isna(r["value"]) else r

    # tab:liberoplus Total from the source-suite and difficulty panels of tab:liberoplus-breakdown
    total = get("tab:liberoplus", "SimpleMemVLA", "Total")
    bd = columns[columns["table"] == "tab:liberoplus-breakdown"]
    if total is not None and len(bd):
        for group, unlabelled in (("By source suite", 0), ("By difficulty level", LIBERO_PLUS_UNLABELLED)):
            specs = bd[bd["column_group"] == group].to_dict("records")
            parts = [(get("tab:liberoplus-breakdown", "SimpleMemVLA", s["column"]), s) for s in specs]
            if any(p is None for p, _ in parts):
                continue
            n = sum(float(s["weight"]) for _, s in parts)
            num = sum(float(p["value"]) * float(s["weight"]) for p, s in parts)
            prop = sum(_half_unit(_decimals(p)) * float(s["weight"]) for p, s in parts)
            rule = (f"pooled over tab:liberoplus-breakdown '{group}' with its printed task counts "
                    f"({'; '.join(str(int(s['weight'])) for _, s in parts)})")
            if unlabelled == 0:
                out.append(_check(total, num / n, prop / n, rule, f"counts sum to {int(n)}"))
            else:
                rule += f", plus {unlabelled} unlabelled tasks at an unknown rate in [0, 100]"
                lo = (num - prop) / LIBERO_PLUS_TASKS
                hi = (num + prop + 100.0 * unlabelled) / LIBERO_PLUS_TASKS
                out.append(_range_check(total, lo, hi, rule))

    # tab:liberoplus Noise from the per-type Overall of tab:liberoplus-noise (type sizes not printed)
    noise = get("tab:liberoplus", "SimpleMemVLA", "Noise")
    nz = columns[(columns["table"] == "tab:liberoplus-noise") & (columns["header"] == "Overall")]
    if noise is not None and len(nz):
        parts = [get("tab:liberoplus-noise", "SimpleMemVLA", c) for c in nz["column"]]
        if all(p is not None for p in parts):
            lo = min(float(p["value"]) - _half_unit(_decimals(p)) for p in parts)
            hi = max(float(p["value"]) + _half_unit(_decimals(p)) for p in parts)
            out.append(_range_check(noise, lo, hi, "pooled over the five corruption types of tab:liberoplus-noise "
                                    "(type sizes not printed): must lie within their range"))

    # tab:robomme AVG against the two-decimal AVG of tab:robomme-full
    for rec in df[(df["table"] == "tab:robomme") & (df["column"] == "AVG") & df["value"].notna()].to_dict("records"):
        full = get("tab:robomme-full", rec["method"], "AVG")
        if full is None:
            continue
        out.append(_check(rec, float(full["value"]), _half_unit(_decimals(full)),
                          "same number as the AVG of tab:robomme-full, rounded to one decimal"))

    # repeated rows: tab:swa-results' first row repeats tab:rmbench; tab:real-world repeats the configs Overall
    for rec in df[(df["table"] == "tab:swa-results") & ~df["ranked"].astype(bool) & df["value"].notna()].to_dict("records"):
        src = get("tab:rmbench", rec["method"], rec["column"])
        if src is not None:
            out.append(_check(rec, float(src["value"]), 0.0, "repeats the same cell of tab:rmbench"))
    for rec in df[(df["table"] == "tab:real-world") & df["value"].notna()].to_dict("records"):
        src = get("tab:real-world-configs", rec["method"], f"{rec['column']}/Overall")
        if src is not None:
            out.append(_check(rec, float(src["value"]), 0.0,
                              "same as the Overall of tab:real-world-configs (successes/trials)",
                              f"{src['n_success']}/{src['n_trials']}"))
    return out


def audit_averages(df: pd.DataFrame, columns: pd.DataFrame | None = None) -> list[Check]:
    """Every recomputable aggregate, with its status: agree, disagree or unverifiable.

    ``columns`` defaults to the shipped ``columns.csv``. Within-table rules come from its
    ``aggregation``/``parts``/``weight`` fields; aggregates whose parts sit in another table (RoboMME
    categories from the per-task table, LIBERO-Plus Total from the breakdowns, repeated rows) are
    checked as well.
    """
    if columns is None:
        columns = load_columns()
    return _rule_checks(df, columns) + _cross_checks(df, columns)


def recompute_averages(df: pd.DataFrame, columns: pd.DataFrame | None = None) -> list[Disagreement]:
    """The printed averages that their printed parts do not reproduce within rounding.

    Nothing is corrected: the printed value stays as published and the disagreement is listed.
    """
    return [Disagreement(c.method, c.suite, c.table, c.column, c.printed, float(c.recomputed), c.rule,
                         c.tolerance, c.detail)
            for c in audit_averages(df, columns) if c.status == "disagree"]
