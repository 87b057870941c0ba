"""The ``mikasa-late`` suite: memarena's late-cue variant of MIKASA-Robo's ``-Long`` colour tasks.

* The card (pure): every task is a MIKASA ``-Long`` id behind a lead drawn from the episode's seed
  alone (50-250 steps), its step limit the base task's plus the longest lead, ``mikasa-long``'s memory
  configuration and readers, and the base task's memory query.
* On the real simulator: during the lead the table is empty and nothing can be touched, the cue is
  shown on steps ``[L, L + cue)``, the cubes return when the privileged state says the answer phase
  begins, and the executor given the true latent solves the task.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from sims import needs_mikasa

from memarena.cards.mikasa_late import LEAD_STEPS, PREFIX, base_task, lead_steps
from memarena.episode import EpisodeKey
from memarena.reference.latents import family_of, latent_for
from memarena.registry import SUITES

LATE_RC = "late/RememberColor3-Long-VLA-v0"


def test_the_card_is_mikasas_long_tasks_behind_a_lead_under_the_long_memory_configuration():
    spec, long = SUITES.get("mikasa-late"), SUITES.get("mikasa-long")
    assert spec.memory == long.memory and spec.checkpoints == "mikasa-long"  # one set of readers reads both
    assert [t.name for t in spec.card.tasks] == [LATE_RC, "late/BunchOfColors3-Long-VLA-v0"]
    for t in spec.card.tasks:
        base = long.card.task(base_task(t.name))
        assert t.name == PREFIX + base.name and t.attrs["variant"] == "memarena" and t.attrs["lead_steps"] == [50, 250]
        assert t.max_steps == base.max_steps + LEAD_STEPS[1] and t.episodes == base.episodes
        assert t.max_steps / spec.memory.control_hz <= spec.memory.window_s  # native's window holds the whole episode
    assert spec.card.seed_base == long.card.seed_base and "memarena" in spec.card.title


def test_the_lead_is_drawn_from_the_seed_alone_uniformly_over_its_range():
    leads = [lead_steps(4242424242 + i) for i in range(2000)]
    assert leads[:20] == [lead_steps(4242424242 + i) for i in range(20)]  # the same seed, the same lead
    assert min(leads) == LEAD_STEPS[0] and max(leads) == LEAD_STEPS[1]
    assert abs(np.mean(leads) - sum(LEAD_STEPS) / 2) < 5 and len(set(leads)) > 0.95 * (LEAD_STEPS[1] - LEAD_STEPS[0] + 1)



def test_memarena_ls_lists_the_late_tasks_without_importing_a_simulator():
    import os
    import subprocess
    import sys

    code = ("import runpy, sys\n"
            "sys.argv = ['memarena', 'ls', 'tasks', '--suite', 'mikasa-late']\n"
            "try:\n    runpy.run_module('memarena', run_name='__main__')\n"
            "except SystemExit as exc:\n    assert not exc.code, exc.code\n"
            "print('imported', sorted(m for m in ('mani_skill', 'mikasa_robo_suite', 'sapien', 'torch') if m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "COLUMNS": "200"})
    assert res.returncode == 0, res.stderr
    assert LATE_RC in res.stdout and "late/BunchOfColors3-Long-VLA-v0" in res.stdout and " 850 " in res.stdout
    assert "imported []" in res.stdout

def test_a_late_task_has_its_base_tasks_memory_query():
    spec, base = latent_for(LATE_RC), latent_for("RememberColor3-Long-VLA-v0")
    assert spec.task == LATE_RC and (spec.kind, spec.n, spec.head) == (base.kind, base.n, base.head)
    assert family_of(LATE_RC) == "touch" and family_of("late/BunchOfColors3-Long-VLA-v0") == "colors"


def _phases(adapter, key) -> tuple[int, int, int, list[dict]]:
    frames, _ = adapter.reset(key, render=_none())
    state = frames[0].privileged["state"]
    lead, end, empty = (int(np.asarray(state[k]).reshape(-1)[0])
                        for k in ("cue_start_per_env", "cue_steps_per_env", "empty_steps_per_env"))
    seen = [frames[0].privileged]
    for _ in range(end + empty + 2):
        seen.append(adapter.step(np.zeros(adapter.action_spec.dim, np.float32), render=_none()).frames[-1].privileged)
    return lead, end, empty, seen


def _none():
    from memarena.demand import RENDER_NONE

    return RENDER_NONE


@needs_mikasa
def test_the_table_is_empty_during_the_lead_the_cue_follows_it_and_the_cubes_return_at_the_answer_phase():
    from memarena.adapters.mikasa_late import MikasaLateAdapter
    from memarena.policies.actors.oracle_mikasa import answer_step

    spec = SUITES.get("mikasa-late")
    adapter = MikasaLateAdapter(spec)
    adapter.make(LATE_RC)
    try:
        key = EpisodeKey(spec.name, LATE_RC, 0, 1)
        lead, end, empty, seen = _phases(adapter, key)
    finally:
        adapter.close()
    assert lead == lead_steps(1) and 10 <= end - lead <= 100  # the base task's cue length, after the lead
    true = int(np.asarray(seen[0]["oracle_info"]).reshape(-1)[0])

    def shown(p):  # cubes on the table (hidden ones sit at z = 1000)
        return {int(n.split("_")[1]) for n, pose in p["actors"].items() if n.startswith("cube_") and pose[2] < 0.5}

    assert all(not shown(seen[t]) for t in range(1, lead))  # the lead: an empty table
    assert all(shown(seen[t]) == {true} for t in range(lead + 1, end))  # the cue: the true cube alone
    assert all(not shown(seen[t]) for t in range(end + 1, end + empty))  # the delay
    assert shown(seen[end + empty + 1]) == {0, 1, 2}  # the answer phase: every cube is back
    assert answer_step(seen[-1]["state"]) == end + empty


@needs_mikasa
def test_the_executor_ceiling_solves_a_late_task_and_its_rows_say_so(tmp_path):
    from memarena.run.results import load_runs
    from memarena.run.runner import RunConfig, run

    summary = run(RunConfig(suite="mikasa-late", policy="symbolic-gt", actor="reference", actor_options={"latent": "true"},
                            tasks=(LATE_RC,), episodes=1, workers=1, output=tmp_path, run_name="ceiling"))
    assert summary.counted == 1 and summary.successes == 1
    rows = load_runs([summary.run_dir]).rows
    assert rows["task"].tolist() == [LATE_RC] and rows["suite"].tolist() == ["mikasa-late"]
    acted = json.loads(rows["info"].iloc[0])["actor"]
    assert acted["answer_reads"] > 0 and acted["answer_changes"] == 0
    assert int(rows["steps"].iloc[0]) > lead_steps(SUITES.get("mikasa-late").card.seed_base)  # it ran past the lead


@pytest.mark.parametrize("bad", ["RememberColor3-Long-VLA-v0", "late/RememberColour3-Long-VLA-v0"])
def test_an_unknown_late_task_is_refused_with_the_suites_tasks(bad):
    from memarena.errors import UnknownName

    pytest.importorskip("mani_skill")
    from memarena.adapters.mikasa_late import MikasaLateAdapter

    with pytest.raises(UnknownName, match="late/RememberColor3-Long-VLA-v0"):
        MikasaLateAdapter(SUITES.get("mikasa-late")).make(bad)


def test_the_long_readers_read_a_late_task_through_its_base_task_and_the_plan_says_so():
    from memarena.policies.actors.reference import ReferenceActor
    from memarena.reference.latents import covers

    assert covers(["RememberColor3-Long-VLA-v0"], LATE_RC)
    assert not covers(["RememberColor3-Long-VLA-v0"], "late/BunchOfColors3-Long-VLA-v0")
    assert not covers([LATE_RC], "RememberColor3-Long-VLA-v0")  # a late reader does not read the base task
    spec = SUITES.get("mikasa-late")
    name, covered = ReferenceActor.covered_tasks(spec, {"memory": "native"})
    assert name == "mikasa-long-native.pt" and {t.name for t in spec.card.tasks} <= set(covered)
    notices = ReferenceActor.option_defaults(spec, "native", {})["notices"]
    assert any("reader of the base task" in n and LATE_RC in n for n in notices)
    assert "notices" not in ReferenceActor.option_defaults(SUITES.get("mikasa-long"), "native", {})


@needs_mikasa
def test_the_native_reader_plays_a_late_task_and_reads_its_answer(tmp_path):
    import hashlib

    from memarena.checkpoints import shipped_checkpoint
    from memarena.run.results import load_runs
    from memarena.run.runner import RunConfig, run

    summary = run(RunConfig(suite="mikasa-late", policy="native", actor="reference", tasks=(LATE_RC,), episodes=1,
                            workers=1, output=tmp_path, run_name="native"))
    rows = load_runs([summary.run_dir]).rows
    assert rows["status"].tolist() == ["ok"]  # not TaskNotCovered
    assert rows["checkpoint_sha256"].iloc[0] == hashlib.sha256(shipped_checkpoint("mikasa-late", "native").read_bytes()).hexdigest()
    assert json.loads(rows["info"].iloc[0])["actor"]["answer_reads"] > 0


def test_the_stored_late_comparison_is_the_shipped_long_readers_and_the_docs_quote_its_table():
    """``results/comparison-late/``: the ceiling and all six interfaces, n = 20 per cell, read by the
    shipped ``mikasa-long`` readers; both tasks count; native's first answers lie above retrieval's,
    compression's and the recurrent state's on the set of colours; docs/reference.md prints the table
    the rows give."""
    import hashlib
    from pathlib import Path

    from memarena.checkpoints import shipped_checkpoint
    from memarena.report import comparison

    rows, probe = comparison.load_stored(comparison.COMPARISON_LATE_DIR)
    assert (rows["status"] == "ok").all() and (rows["suite"] == "mikasa-late").all()
    for memory in ("native", "retrieval", "compression", "recurrent", "symbolic-gt", "current"):
        sha = hashlib.sha256(shipped_checkpoint("mikasa-late", memory).read_bytes()).hexdigest()
        assert set(rows.loc[rows["policy"].eq(memory) & rows["checkpoint_sha256"].ne(""), "checkpoint_sha256"]) == {sha}
    table = comparison.comparison_table(rows, probe).set_index(["interface", "task"])
    ran = table.reset_index()
    ran = ran[ran["task"] != "mean"]
    assert set(ran["interface"]) == {"ceiling", "native", "retrieval", "compression", "recurrent", "symbolic-gt",
                                     "current"} and (ran["n"] == 20).all()
    assert set(ran["task"]) == {LATE_RC[:-7], "late/BunchOfColors3-Long"} and len(ran) == 14
    checks = comparison.task_checks(table.reset_index())
    assert checks["counts"].all() and len(checks) == 2
    bunch = "late/BunchOfColors3-Long"
    for other in ("retrieval", "compression", "recurrent"):
        assert table.loc[("native", bunch), "first_ci_low"] > table.loc[(other, bunch), "first_ci_high"], other
    doc = (Path(__file__).resolve().parents[1] / "docs" / "reference.md").read_text()

    def cell(iface, task):
        r = table.loc[(iface, task)]
        return f"{100 * r['first_success']:.0f} [{100 * r['first_ci_low']:.0f}, {100 * r['first_ci_high']:.0f}]"

    for iface in ("ceiling", "native", "retrieval", "compression", "recurrent", "symbolic-gt", "current"):
        name = "floor (current)" if iface == "current" else iface
        assert f"| {name} | {cell(iface, LATE_RC[:-7])} | {cell(iface, bunch)} | {cell(iface, 'mean')} |" in doc, iface
