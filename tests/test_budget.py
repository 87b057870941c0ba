"""Retrieval's budget swept (``memarena.report.budget``, ``memarena.reference.budget``).

* The table (pure): per task, native's window and retrieval at each K, the coverage measured on
  held-out recordings beside the closed-loop rows; K = 8 and native come from the stored comparisons,
  K = 16 and 32 from the sweep's own rows; a K without rows says "not run".
* The stored sweep (real data): its coverage is what ``retrieval_coverage`` gives on the shipped
  held-out episodes, its rows are the shipped retrieval reader read through the K they say, and the
  report prints its table.
"""

from __future__ import annotations

import pandas as pd

from memarena.report.budget import BUDGET_DIR, budget_markdown, budget_table, load_sweep

TASK = "SeqOfColors3-Long-VLA-v0"


def _rows(policy: str, successes: list[bool], changes: list[int], tokens: float, **extra) -> pd.DataFrame:
    return pd.DataFrame({"run_id": f"r-{policy}", "actor": "reference", "policy": policy, "task": TASK, "status": "ok",
                         "checkpoint_sha256": "ab" * 32, "episode_index": range(len(successes)), "success": successes,
                         "answer_changes": changes, "tokens_per_decision_mean": tokens, **extra})


def test_the_table_puts_each_budget_beside_natives_window_with_its_coverage_and_cost():
    cover = pd.DataFrame({"suite": "mikasa-long", "task": TASK, "k": [8, 16, 32], "decisions": 347,
                          "covered": [0.86, 0.997, 1.0], "episodes": 12, "cue_frames": 4.0, "samples": 26.0})
    compared = pd.concat([_rows("native", [True, True, False, False], [0, 1, 0, 0], 900.0),
                          _rows("retrieval", [True, False, False, False], [0, 0, 0, 0], 600.0),
                          _rows("current", [False] * 4, [0] * 4, 100.0)])
    sweep = _rows("retrieval", [True, True, True, False], [0, 0, 2, 0], 1100.0, k=16)
    table = budget_table(cover, sweep, compared)
    assert table["interface"].tolist() == ["native", "retrieval", "retrieval", "retrieval"]
    assert pd.isna(table["k"].iloc[0]) and table["k"].iloc[1:].tolist() == [8, 16, 32]
    native = table.iloc[0]
    assert native["coverage"] == 1.0 and native["first_successes"] == 1 and native["successes"] == 2
    k8, k16, k32 = (table.iloc[i] for i in (1, 2, 3))
    assert (k8["coverage"], k8["n"], k8["successes"], k8["tokens"]) == (0.86, 4, 1, 600.0)  # from the comparison
    assert (k16["coverage"], k16["successes"], k16["first_successes"], k16["tokens"]) == (0.997, 3, 2, 1100.0)
    assert k32["n"] == 0
    md = budget_markdown(table)
    assert "| SeqOfColors3-Long | retrieval | K = 16 | 99.7% of 347 | 50 [15, 85] (n=4) | 75 [30, 95] | 1100 |" in md
    assert "| SeqOfColors3-Long | retrieval | K = 32 | 100% of 347 | not run | not run | – |" in md
    assert "| SeqOfColors3-Long | native | window (every sample) | 100% of 347 |" in md


def test_nothing_stored_gives_no_table(tmp_path):
    cover, rows = load_sweep(tmp_path)
    assert cover.empty and rows.empty and budget_table(cover, rows, pd.DataFrame()).empty


def test_the_stored_sweep_is_the_shipped_retrieval_reader_read_through_the_k_its_rows_say():
    import hashlib

    from memarena.checkpoints import shipped_checkpoint

    cover, rows = load_sweep()
    assert set(cover["k"]) == {8, 16, 32} and set(rows["k"]) == {16, 32}
    assert (rows["policy"] == "retrieval").all() and (rows["status"] == "ok").all()
    sha = {hashlib.sha256(shipped_checkpoint(s, "retrieval").read_bytes()).hexdigest() for s in ("mikasa-long",)}
    assert set(rows["checkpoint_sha256"]) == sha
    assert all(run_id.endswith(f"-k{k}-n20") for run_id, k in zip(rows["run_id"], rows["k"]))
    # more picks cost more tokens on every task the sweep ran
    for task, g in rows.groupby("task"):
        per_k = g.groupby("k")["tokens_per_decision_mean"].mean()
        assert per_k[32] > per_k[16], task
    # and hold at least as much of the evidence
    for task, g in cover.groupby("task"):
        covered = g.set_index("k")["covered"]
        assert covered[8] <= covered[16] <= covered[32] + 1e-9, task


def test_the_stored_coverage_is_what_the_mechanism_gives_on_the_shipped_held_out_episodes():
    from pathlib import Path

    from memarena.reference.mechanism import retrieval_coverage

    cover, _ = load_sweep()
    stored = cover[(cover["task"] == TASK) & (cover["k"] == 16)].iloc[0]
    fresh = retrieval_coverage(Path("memarena/checkpoints/probe/mikasa-long"), "mikasa-long", 16, [TASK]).iloc[0]
    assert (fresh["decisions"], round(fresh["covered"], 9)) == (stored["decisions"], round(stored["covered"], 9))


def test_the_report_prints_the_stored_sweep():
    from memarena.report.markdown import comparison_markdown

    md = comparison_markdown(pd.DataFrame())
    assert f"## Retrieval's budget swept (`results/{BUDGET_DIR.name}/`)" in md
    assert "| SeqOfColors3-Long | retrieval | K = 32 |" in md and "| late/RememberColor3-Long | native |" in md


def test_docs_quote_the_stored_sweep_as_the_report_computes_it():
    from pathlib import Path

    from memarena.report import comparison

    cover, sweep = load_sweep()
    stored = pd.concat([comparison.load_stored(c.directory)[0] for c in comparison.STORED.values()], ignore_index=True)
    table = budget_table(cover, sweep, stored)
    doc = (Path(__file__).resolve().parents[1] / "docs" / "reference.md").read_text()
    for task, g in table[table["n"] > 0].groupby("task", sort=False):
        cells = [f"{100 * r.first_success:.0f} [{100 * r.first_ci_low:.0f}, {100 * r.first_ci_high:.0f}] · "
                 f"{100 * r.coverage:.0f}% · {r.tokens:.0f}" for r in g.itertuples()]
        assert f"| {task.replace('-VLA-v0', '')} | " + " | ".join(cells) + " |" in doc, task


def test_a_resumed_sweep_run_logs_what_this_call_ran_and_the_rows_already_there(tmp_path, monkeypatch):
    """Each K's line is the stored comparisons' form (``comparison.summary_line``), named by its K."""
    from memarena.reference import budget as sweep
    from memarena.run.runner import RunSummary

    monkeypatch.setattr(sweep, "run", lambda config: RunSummary(tmp_path / config.run_name, planned=40,
                                                                already_done=40))
    said = []
    sweep.run_sweep("mikasa-long", ("A",), 20, (16,), tmp_path, log=said.append)
    assert said == [f"retrieval k=16: 0/0 successes in the 0 episodes run now (0 errors, 0 infra; 40 already in "
                    f"{tmp_path / 'ksweep-mikasa-long-retrieval-k16-n20'})"]


def test_a_folder_holding_a_retrained_retrieval_reader_is_swept_under_its_own_run_names(tmp_path, monkeypatch):
    """``checkpoints=DIR`` sweeps the reader of the shipped name in DIR, under run names that end with
    DIR's name (as the comparison's ``run_rows``), so its rows never resume into the shipped reader's."""
    from memarena.reference import budget as sweep
    from memarena.run.runner import RunSummary

    configs = []
    monkeypatch.setattr(sweep, "run", lambda config: configs.append(config) or RunSummary(tmp_path, planned=0))
    sweep.run_sweep("mikasa-late", ("A",), 20, (16, 32), tmp_path, log=lambda m: None, checkpoints=tmp_path / "cover")
    assert [c.run_name for c in configs] == ["ksweep-mikasa-late-retrieval-k16-n20-cover",
                                             "ksweep-mikasa-late-retrieval-k32-n20-cover"]
    # mikasa-late runs the mikasa-long readers: the file is named by the suite they were trained on
    assert {c.actor_options["checkpoint"] for c in configs} == {str(tmp_path / "cover" / "mikasa-long-retrieval.pt")}
    assert [c.memory_options for c in configs] == [{"k": 16}, {"k": 32}]
    configs.clear()
    sweep.run_sweep("mikasa-late", ("A",), 20, (16,), tmp_path, log=lambda m: None)
    assert configs[0].run_name == "ksweep-mikasa-late-retrieval-k16-n20"
    assert configs[0].actor_options == {"memory": "retrieval"}
