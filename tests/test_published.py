"""The published-results data against the paper, its schema, and the recomputation of its averages.

The sampled cells below are typed in from the paper's tex tables, not read from the CSVs.
"""

from __future__ import annotations

import math
import shutil

import pandas as pd
import pytest

from memarena.report.layouts import published_suites
from memarena.report.published import (
    Disagreement,
    audit_averages,
    default_path,
    load_columns,
    load_published,
    recompute_averages,
    validate,
)


@pytest.fixture(scope="module")
def df() -> pd.DataFrame:
    return load_published()


@pytest.fixture(scope="module")
def columns() -> pd.DataFrame:
    return load_columns()


def cell(df, table, method, column):
    rows = df[(df["table"] == table) & (df["method"] == method) & (df["column"] == column)]
    assert len(rows) == 1, (table, method, column, len(rows))
    return rows.iloc[0]


# (table, method, column, value as printed; None for "--")
PAPER_CELLS = [
    # tab:rmbench
    ("tab:rmbench", "DP", "SwapT", 20),
    ("tab:rmbench", "MemoryWAM", "Press", 87),
    ("tab:rmbench", "DIM-WAM", "M(n) Avg", 56.3),
    ("tab:rmbench", "EventVLA", "Overall", 67.8),
    ("tab:rmbench", "SimpleMemVLA", "Obs&PU", 65),
    ("tab:rmbench", "SimpleMemVLA", "Place-Mat", 100),
    ("tab:rmbench", "HiMem-WAM", "Place-Mat", None),
    ("tab:rmbench", "pi0.5", "M(1) Avg", 14.4),
    # tab:swa-results
    ("tab:swa-results", "SimpleMemVLA + SWA streaming (evicted cache)", "Obs&PU", 56),
    ("tab:swa-results", "SimpleMemVLA + SWA streaming (evicted cache)", "Battery", 71),
    ("tab:swa-results", "SimpleMemVLA + SWA streaming (evicted cache)", "Place-Mat", 99),
    ("tab:swa-results", "SimpleMemVLA + SWA streaming (evicted cache)", "Overall", 91.0),
    ("tab:swa-results", "SimpleMemVLA", "M(n) Avg", 97.0),
    # tab:robomme
    ("tab:robomme", "Human Performance", "Permanence", 91),
    ("tab:robomme", "GroundSG+GT VLM", "AVG", 84.1),
    ("tab:robomme", "FrameSamp+Modul", "Imitation", 51.4),
    ("tab:robomme", "WeaveLA", "Reference", 12.5),
    ("tab:robomme", "SimpleMemVLA (Token Compression)", "AVG", 22.6),
    ("tab:robomme", "SimpleMemVLA", "Counting", 91.5),
    ("tab:robomme", "RMT+Expert", "Reference", 14.7),
    # tab:robomme-full
    ("tab:robomme-full", "SimpleSG+GT VLM", "BinFill", 85.78),
    ("tab:robomme-full", "RMT+Modul", "InsPeg", 2.21),
    ("tab:robomme-full", "MemER", "PickHL", 70.67),
    ("tab:robomme-full", "SimpleMemVLA (Token Compression)", "AVG", 22.625),
    ("tab:robomme-full", "SimpleMemVLA", "V-Repk", 64),
    ("tab:robomme-full", "SimpleSG+QwenVL", "AVG", 29),
    ("tab:robomme-full", "pi0.5 w/ past actions", "PickX", 58.33),
    ("tab:robomme-full", "TTT+Expert", "InsPeg", 0.89),
    # tab:mikasa
    ("tab:mikasa", "CronusVLA", "Intercept", 5),
    ("tab:mikasa", "MemoryVLA++", "ShellGame", 97),
    ("tab:mikasa", "GMP", "RC-3", 80),
    ("tab:mikasa", "SimpleMemVLA", "RC-9", 59),
    ("tab:mikasa", "Octo", "Avg", 31.6),
    # tab:robomemarena
    ("tab:robomemarena", "FrameSamp+Modul", "Transferring/TSR", 63.8),
    ("tab:robomemarena", "PrediMem", "Sequence/CSR", 89.5),
    ("tab:robomemarena", "Ground truth (oracle)", "Average/CSR", 64.8),
    ("tab:robomemarena", "SimpleMemVLA", "Occlusion/TSR", 64.3),
    ("tab:robomemarena", "HiF-VLA", "Counting/TSR", 8.6),
    # tab:libero
    ("tab:libero", "TraceVLA", "Long", 54.1),
    ("tab:libero", "RIPT-VLA", "Avg", 97.5),
    ("tab:libero", "RIPT-VLA", "Goal", None),
    ("tab:libero", "CronusVLA", "Object", 99.6),
    ("tab:libero", "SimpleMemVLA", "Goal", 98.0),
    ("tab:libero", "pi0-FAST", "Spatial", 96.4),
    # tab:liberoplus
    ("tab:liberoplus", "OpenVLA", "Camera", 0.8),
    ("tab:liberoplus", "pi0", "Noise", 79.0),
    ("tab:liberoplus", "OpenVLA-OFT_m", "Light", 92.7),
    ("tab:liberoplus", "Fast-WAM", "Total", 51.5),
    ("tab:liberoplus", "SimpleMemVLA", "Total", 78.4),
    ("tab:liberoplus", "MemoryVLA", "Layout", 84.7),
    # tab:liberoplus-breakdown
    ("tab:liberoplus-breakdown", "SimpleMemVLA", "suite/Goal", 75.0),
    ("tab:liberoplus-breakdown", "SimpleMemVLA", "suite/Long", 73.1),
    ("tab:liberoplus-breakdown", "SimpleMemVLA", "difficulty/Level 1", 90.5),
    ("tab:liberoplus-breakdown", "SimpleMemVLA", "difficulty/Level 5", 56.3),
    # tab:liberoplus-noise
    ("tab:liberoplus-noise", "SimpleMemVLA", "Motion blur/Low", 100),
    ("tab:liberoplus-noise", "SimpleMemVLA", "Glass blur/Overall", 85.7),
    ("tab:liberoplus-noise", "SimpleMemVLA", "Fog/High", 39),
    ("tab:liberoplus-noise", "SimpleMemVLA", "Zoom blur/Mid", 77),
    # tab:real-world
    ("tab:real-world", "SimpleMemVLA", "Cover Blocks", 58.3),
    ("tab:real-world", "SimpleMemVLA", "Put Back Block", 70.0),
    # tab:real-world-configs (printed as successes/trials)
    ("tab:real-world-configs", "SimpleMemVLA", "Cover Blocks/RGB", 80),
    ("tab:real-world-configs", "SimpleMemVLA", "Cover Blocks/BGR", 30),
    ("tab:real-world-configs", "SimpleMemVLA", "Put Back Block/Down", 90),
    ("tab:real-world-configs", "SimpleMemVLA", "Put Back Block/Left", 40),
]


@pytest.mark.parametrize("table,method,column,expected", PAPER_CELLS)
def test_cell_matches_paper(df, table, method, column, expected):
    row = cell(df, table, method, column)
    if expected is None:
        assert math.isnan(row["value"]) and row["printed"] == "--"
    else:
        assert row["value"] == pytest.approx(expected, abs=1e-9)


def test_every_table_is_sampled(df):
    sampled = {t for t, *_ in PAPER_CELLS}
    assert sampled == set(df["table"])
    for t in sampled:
        n_cells = int((df["table"] == t).sum())
        assert sum(1 for x in PAPER_CELLS if x[0] == t) >= min(3, n_cells), t


def test_real_world_counts_match_paper(df, columns):
    # tab:real-world: Cover Blocks 180 demos, 6 configs, 35/60; Put Back Block 308, 4, 28/40
    rw = columns[columns["table"] == "tab:real-world"].set_index("column")
    assert rw.loc["Cover Blocks", ["n_demos", "n_configs"]].tolist() == ["180", "6"]
    assert rw.loc["Put Back Block", ["n_demos", "n_configs"]].tolist() == ["308", "4"]
    pb = cell(df, "tab:real-world", "SimpleMemVLA", "Put Back Block")
    assert (pb["n_success"], pb["n_trials"]) == (28, 40)
    cfg = cell(df, "tab:real-world-configs", "SimpleMemVLA", "Cover Blocks/GBR")
    assert (cfg["printed"], cfg["n_success"], cfg["n_trials"]) == ("7/10", 7, 10)


# (table, number of printed rows, number of columns) as in the paper
TABLE_SHAPES = {
    "tab:rmbench": (10, 13),
    "tab:swa-results": (2, 13),
    "tab:robomme": (28, 5),
    "tab:robomme-full": (27, 17),
    "tab:mikasa": (9, 6),
    "tab:robomemarena": (8, 10),
    "tab:libero": (14, 5),
    "tab:liberoplus": (14, 8),
    "tab:liberoplus-breakdown": (1, 9),
    "tab:liberoplus-noise": (1, 20),
    "tab:real-world": (1, 2),
    "tab:real-world-configs": (1, 12),
}


def test_table_shapes(df):
    for table, (n_rows, n_cols) in TABLE_SHAPES.items():
        t = df[df["table"] == table]
        assert t["method"].nunique() == n_rows, table
        assert t["column"].nunique() == n_cols, table
        assert len(t) == n_rows * n_cols, table
        assert sorted(t["order"].unique()) == list(range(1, n_rows + 1)) or n_rows == 1, table
    assert set(df["table"]) == set(TABLE_SHAPES)


def test_missing_cells_are_the_papers_dashes(df):
    missing = df[df["value"].isna()]
    rmb = missing[missing["table"] == "tab:rmbench"]
    assert set(rmb["column"]) == {"Place-Mat"} and len(rmb) == 9
    lib = missing[missing["table"] == "tab:libero"]
    assert set(lib["method"]) == {"RIPT-VLA"} and len(lib) == 4
    assert len(missing) == 13


def test_suites_and_row_metadata(df):
    assert set(df["suite"]) == set(published_suites())
    ref = set(df.loc[df["reference_only"], "method"])
    assert ref == {"Human Performance", "SimpleSG+GT VLM", "GroundSG+GT VLM", "Ground truth (oracle)", "GMP"}
    assert cell(df, "tab:rmbench", "DP", "Obs&PU")["group"] == "One specialist model per task"
    assert cell(df, "tab:rmbench", "SimpleMemVLA", "Obs&PU")["group"] == "Single multi-task checkpoint"
    assert cell(df, "tab:libero", "ContextVLA", "Avg")["group"] == "Memory-augmented VLAs"
    assert cell(df, "tab:robomme", "TTT+Modul", "AVG")["group"] == "Recurrent"
    assert cell(df, "tab:robomme", "SimpleMemVLA", "AVG")["memory_family"] == "native-video"
    assert cell(df, "tab:robomme", "SimpleMemVLA (Retrieval)", "AVG")["memory_family"] == "retrieval"
    assert cell(df, "tab:robomme", "MemER", "AVG")["memory_family"] == "retrieval"
    assert cell(df, "tab:mikasa", "MemoryVLA", "Avg")["citation"] == "memoryvla"
    assert cell(df, "tab:robomemarena", "FrameSamp+Modul", "Average/TSR")["citation"] == "robomme"
    assert cell(df, "tab:libero", "pi0-FAST", "Avg")["citation"] == "pifast"
    assert cell(df, "tab:rmbench", "SimpleMemVLA", "Overall")["emphasis"] == "bold"
    assert cell(df, "tab:robomme-full", "FrameSamp+Modul", "AVG")["emphasis"] == "underline"
    rw = cell(df, "tab:real-world", "SimpleMemVLA", "Cover Blocks")
    assert (rw["n_success"], rw["n_trials"]) == (35, 60)
    # the three RoboMME rebuilds and the repeated SWA baseline row are not ranked
    unranked = set(df.loc[~df["ranked"] & ~df["reference_only"], "method"])
    assert unranked == {"SimpleMemVLA (Retrieval)", "SimpleMemVLA (Token Compression)",
                        "SimpleMemVLA (Recurrent State)", "SimpleMemVLA"}


def test_columns_describe_every_cell_and_the_papers_weights(df, columns):
    assert set(zip(df["table"], df["column"])) == set(zip(columns["table"], columns["column"]))
    for table, g in columns.groupby("table"):
        assert sorted(g["col_order"]) == list(range(1, len(g) + 1)), table
    rmb = columns[(columns["table"] == "tab:rmbench") & (columns["column"] == "Overall")].iloc[0]
    assert "Place-Mat" not in rmb["parts"].split(";") and len(rmb["parts"].split(";")) == 9
    lp = columns[(columns["table"] == "tab:liberoplus") & (columns["column_kind"] == "category")]
    assert dict(zip(lp["column"], lp["weight"])) == {
        "Camera": 1599, "Robot": 1550, "Language": 1537, "Light": 1142, "Background": 1076,
        "Noise": 1601, "Layout": 1525}
    assert lp["weight"].sum() == 10030
    rma = columns[(columns["table"] == "tab:robomemarena") & (columns["metric"] == "TSR")
                  & (columns["column_kind"] == "category")]
    assert list(rma["weight"]) == [4, 11, 7, 4]
    bd = columns[columns["table"] == "tab:liberoplus-breakdown"]
    assert bd.loc[bd["column_group"] == "By source suite", "weight"].sum() == 10030
    assert bd.loc[bd["column_group"] == "By difficulty level", "weight"].sum() == 10030 - 121


# ------------------------------------------------------------------------------------ validation

def test_shipped_data_is_valid(df, columns):
    assert validate(df) == []
    assert validate(df, columns) == []


def _corrupt(df, **changes):
    bad = df.copy()
    for (idx, col), val in changes.items():
        bad.loc[idx, col] = val
    return bad


@pytest.mark.parametrize("mutate,expect", [
    (lambda d: d.assign(value=d["value"].where(d.index != 0, 100.5)), "outside [0, 100]"),
    (lambda d: d.assign(value=d["value"].where(d.index != 0, -1.0)), "outside [0, 100]"),
    (lambda d: d.assign(suite=d["suite"].where(d.index != 3, "robo-mme")), "unknown suite"),
    (lambda d: pd.concat([d, d.iloc[[5]]], ignore_index=True), "duplicate (table, method, column)"),
    (lambda d: d.drop(columns=["citation"]), "missing required columns"),
    (lambda d: d.assign(reference_only=d["reference_only"].astype(str).str.lower()), "boolean"),
    (lambda d: d.assign(column_kind=d["column_kind"].where(d.index != 2, "mean")), "column_kind"),
    (lambda d: d.assign(value=d["value"].astype(object).where(d.index != 1, "12,5")), "numeric"),
    (lambda d: d.assign(unit=d["unit"].where(d.index != 1, "fraction")), "unit"),
    (lambda d: d.assign(table=d["table"].where(d.index != 1, "rmbench")), "tex label"),
])
def test_validator_rejects_corrupted_copies(df, mutate, expect):
    problems = validate(mutate(df))
    assert problems and any(expect in p for p in problems), problems


def test_validator_rejects_value_that_contradicts_printed_text(df):
    i = df.index[(df["table"] == "tab:mikasa") & (df["method"] == "GMP") & (df["column"] == "RC-3")][0]
    bad = df.copy()
    bad.loc[i, "value"] = 71.0
    assert any("differs from printed" in p for p in validate(bad))
    i = df.index[df["value"].isna()][0]
    bad = df.copy()
    bad.loc[i, "note"] = ""
    assert any("without a note" in p for p in validate(bad))


def test_corrupted_csv_files_fail_after_loading(tmp_path):
    for f in default_path().glob("*.csv"):
        shutil.copy(f, tmp_path / f.name)
    assert validate(load_published(tmp_path)) == []
    text = (tmp_path / "mikasa.csv").read_text().splitlines()
    header = text[0].split(",")
    row = text[1].split(",")
    row[header.index("reference_only")] = "yes"
    row[header.index("value")] = "abc"
    (tmp_path / "mikasa.csv").write_text("\n".join([text[0], ",".join(row), *text[2:]]) + "\n")
    problems = validate(load_published(tmp_path))
    assert any("reference_only" in p for p in problems)
    assert any("numeric" in p for p in problems)
    single = load_published(default_path() / "libero.csv")
    assert set(single["table"]) == {"tab:libero"} and validate(single) == []


# ---------------------------------------------------------------------------------- recomputation

#: Every printed average that its parts do not reproduce under the paper's rule:
#: (method, table, column, printed, recomputed rounded to 2 decimals).
EXPECTED_DISAGREEMENTS = {
    ("EventVLA", "tab:rmbench", "Overall", 67.8, 67.89),
    ("pi0.5", "tab:robomemarena", "Average/CSR", 38.7, 38.58),
    ("HiF-VLA", "tab:robomemarena", "Average/CSR", 39.8, 40.61),
    ("MemoryVLA", "tab:robomemarena", "Average/CSR", 35.3, 36.13),
    ("MemER", "tab:robomemarena", "Average/CSR", 49.1, 49.30),
    ("PrediMem", "tab:robomemarena", "Average/CSR", 55.2, 55.63),
    ("Ground truth (oracle)", "tab:robomemarena", "Average/CSR", 64.8, 64.05),
    ("Fast-WAM", "tab:liberoplus", "Total", 51.5, 49.96),
    ("MemoryVLA++", "tab:liberoplus", "Total", 73.1, 73.32),
}

#: Printed aggregates whose parts the paper does not print.
EXPECTED_UNVERIFIABLE = {
    ("WeaveLA", "tab:robomme", "Counting"),
    ("WeaveLA", "tab:robomme", "Permanence"),
    ("WeaveLA", "tab:robomme", "Reference"),
    ("WeaveLA", "tab:robomme", "Imitation"),
    ("RIPT-VLA", "tab:libero", "Avg"),
}


def test_recomputed_averages_agree_or_are_pinned(df, columns):
    found = {(d.method, d.table, d.column, d.printed, round(d.recomputed, 2))
             for d in recompute_averages(df, columns)}
    assert found == EXPECTED_DISAGREEMENTS
    for d in recompute_averages(df):
        assert isinstance(d, Disagreement) and d.rule and abs(d.diff) > d.tolerance


def test_audit_covers_every_printed_average(df, columns):
    checks = audit_averages(df, columns)
    unverifiable = {(c.method, c.table, c.column) for c in checks if c.status == "unverifiable"}
    assert unverifiable == EXPECTED_UNVERIFIABLE
    checked = {(c.method, c.table, c.column) for c in checks}
    aggregate_cells = df[df["column_kind"].isin(["average", "total"]) & df["value"].notna()]
    for r in aggregate_cells.itertuples():
        assert (r.method, r.table, r.column) in checked, (r.method, r.table, r.column)
    # every RoboMME category cell is checked against the per-task appendix table
    cats = df[(df["table"] == "tab:robomme") & (df["column_kind"] == "category")]
    assert {(r.method, r.table, r.column) for r in cats.itertuples()} <= checked


def test_rules_reproduce_hand_computed_values(df, columns):
    by_key = {(c.method, c.table, c.column, c.rule.split(":")[0]): c for c in audit_averages(df, columns)}

    def find(method, table, column):
        hits = [c for k, c in by_key.items() if k[:3] == (method, table, column)]
        assert hits, (method, table, column)
        return hits[0]

    # RMBench: DIM-WAM M(n) = (48+87+56+34)/4, Place-Mat excluded
    assert find("DIM-WAM", "tab:rmbench", "M(n) Avg").recomputed == pytest.approx(56.25)
    # SimpleMemVLA Overall = 846/9 (its Place-Mat 100 is not counted)
    assert find("SimpleMemVLA", "tab:rmbench", "Overall").recomputed == pytest.approx(94.0)
    # LIBERO-Plus SimpleMemVLA Total pooled with the task counts
    lp = find("SimpleMemVLA", "tab:liberoplus", "Total")
    expected = (76.9 * 1599 + 68.4 * 1550 + 68.6 * 1537 + 96.4 * 1142 + 96.8 * 1076 + 74.2 * 1601
                + 78.0 * 1525) / 10030
    assert lp.recomputed == pytest.approx(expected) and lp.status == "agree"
    # RoboMemArena SimpleMemVLA TSR weighted 4/11/7/4
    tsr = find("SimpleMemVLA", "tab:robomemarena", "Average/TSR")
    assert tsr.recomputed == pytest.approx((4 * 35.8 + 11 * 64.3 + 7 * 71.4 + 4 * 75.5) / 26)
    # RoboMME Human Counting from the per-task table: (96+100+80+78)/4
    assert find("Human Performance", "tab:robomme", "Counting").recomputed == pytest.approx(88.5)
    # real world: 35/60
    assert find("SimpleMemVLA", "tab:real-world", "Cover Blocks").recomputed == pytest.approx(100 * 35 / 60)


def test_tolerance_is_half_unit_plus_propagated_rounding(df, columns):
    checks = {(c.method, c.table, c.column): c for c in audit_averages(df, columns)
              if not c.rule.startswith(("same", "repeats", "pooled over tab"))}
    # exact integer parts (100 seeds): only the printed half-unit
    assert checks[("EventVLA", "tab:rmbench", "Overall")].tolerance == pytest.approx(0.05)
    # one-decimal parts: 0.05 + 0.05
    assert checks[("MemoryVLA++", "tab:liberoplus", "Total")].tolerance == pytest.approx(0.1)
    # integer (rounded) parts: 0.05 + 0.5
    assert checks[("GMP", "tab:mikasa", "Avg")].tolerance == pytest.approx(0.55)


def test_recomputation_is_pure(df, columns):
    before = df.copy()
    recompute_averages(df, columns)
    audit_averages(df, columns)
    pd.testing.assert_frame_equal(df, before)


def test_recomputation_sees_a_changed_part(df, columns):
    bad = df.copy()
    i = bad.index[(bad["table"] == "tab:mikasa") & (bad["method"] == "Octo") & (bad["column"] == "RC-9")][0]
    bad.loc[i, "value"] = 21.0  # printed 11; Avg 31.6 then recomputes to 33.6
    found = {(d.method, d.table, d.column) for d in recompute_averages(bad, columns)}
    assert ("Octo", "tab:mikasa", "Avg") in found
