"""RememberColor9-Long retrained on a training set that shows every answer (``results/answer-cover/``,
docs/reference.md "Every answer in the training set").

* The shipped long training set misses colour 6 and its probe set colours 1 and 6; the stored extra
  episodes (what ``memarena collect --cover`` adds) close both gaps.
* The stored probe rows are what the stored readers read on those episodes, and the stored runs ran
  the stored readers on the protocol's 20 episodes, all of them ok.
* The docs' table is the stored rows.
"""

from __future__ import annotations

import hashlib
import importlib.util
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from sims import needs_mikasa

from memarena.checkpoints import checkpoint_dir
from memarena.reference.collect import episode_files, load_episode
from memarena.reference.latents import latent_for
from memarena.reference.train import label_gaps

ROOT = Path(__file__).resolve().parents[1]
HERE = ROOT / "results" / "answer-cover"
TASK = "RememberColor9-Long-VLA-v0"


def experiments():
    spec = importlib.util.spec_from_file_location("answer_cover_experiments", HERE / "experiments.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def answers(files) -> dict:
    seen: dict = {}
    for f in files:
        ep = load_episode(f)
        seen.setdefault(ep["meta"]["task"], []).append(np.asarray(ep["latent"][0]))
    return seen


def test_the_extra_episodes_close_the_shipped_sets_gaps():
    train = episode_files(checkpoint_dir() / "train" / "mikasa-long")
    probe = episode_files(checkpoint_dir() / "probe" / "mikasa-long")
    extra_train, extra_probe = episode_files(HERE / "extra" / "train"), episode_files(HERE / "extra" / "probe")
    assert label_gaps(answers(train)) == {TASK: [6]}
    assert label_gaps(answers(train + extra_train)) == {}
    assert {1, 6}.isdisjoint(int(a) for a in answers(probe)[TASK])
    # every answer in at least 3 covered training episodes (--cover 3) and 2 covered probe episodes (--cover 2)
    for files, cover in ((train + extra_train, 3), (probe + extra_probe, 2)):
        for task, values in answers(files).items():
            counts = np.zeros(latent_for(task).n, int)
            for v in values:
                counts[sorted({int(c) for c in np.reshape(v, -1)})] += 1
            assert (counts >= cover).all(), (task, counts)
    assert {f.name for f in train}.isdisjoint(f.name for f in extra_train)
    assert {f.name for f in probe}.isdisjoint(f.name for f in extra_probe)


@needs_mikasa
def test_the_protocol_episodes_the_script_names_are_those_that_draw_colour_6():
    from memarena.reference.collect import answer_at_reset
    from memarena.registry import SUITES, load_object
    from memarena.run.plan import make_plan

    spec = SUITES.get("mikasa-long")
    adapter = load_object(spec.adapter)(spec, **spec.adapter_options)
    try:
        adapter.make(TASK)
        keys = make_plan(spec.card, tasks=(TASK,)).keys
        six = tuple(k.episode_index for k in keys if int(answer_at_reset(adapter, spec.name, TASK, k.episode_index, k.seed)) == 6)
    finally:
        adapter.close()
    assert six == experiments().SIX == (2, 3, 11)


@pytest.mark.parametrize("memory", ["native", "symbolic-gt"])
def test_the_stored_probe_rows_are_what_the_stored_readers_read(memory):
    pytest.importorskip("torch")
    probe = episode_files(checkpoint_dir() / "probe" / "mikasa-long", [TASK]) + episode_files(HERE / "extra" / "probe")
    got = experiments().probe_table(probe, (memory,))
    stored = pd.read_csv(HERE / "probe.csv", dtype={"checkpoint_sha256": str, "config_hash": str})
    stored = stored[stored["memory"] == memory].reset_index(drop=True)
    assert len(got) == len(stored) == 8
    pd.testing.assert_frame_equal(got.reset_index(drop=True), stored, check_dtype=False)


def test_the_stored_runs_ran_the_stored_readers_on_every_protocol_episode():
    runs = pd.read_csv(HERE / "runs.csv")
    assert (runs["status"] == "ok").all() and (runs["task"] == TASK).all()
    from memarena.report.comparison import label

    ran = runs.assign(memory=runs.apply(label, axis=1))
    for memory in experiments().MEMORIES:
        mine = ran[ran["memory"] == memory]
        assert sorted(mine["episode_index"]) == list(range(20)), memory
        sha = hashlib.sha256((HERE / f"mikasa-long-{memory}.pt").read_bytes()).hexdigest()
        assert set(mine["checkpoint_sha256"]) == {sha}, memory


def test_the_docs_table_is_the_stored_rows():
    docs = (ROOT / "docs" / "reference.md").read_text()
    section = docs.split("### Every answer in the training set")[1].split("\n### ")[0]
    runs = pd.read_csv(HERE / "runs.csv")
    table = experiments().side_by_side(runs)
    probe = pd.read_csv(HERE / "probe.csv")
    for memory in experiments().MEMORIES:
        cells = next(line for line in section.splitlines() if line.startswith(f"| {memory} |")).split("|")[2:-1]
        cells = [c.strip() for c in cells]
        want = []
        for reader in ("shipped", "covered"):
            p = probe[(probe["memory"] == memory) & (probe["reader"] == reader)].set_index("answers")["accuracy"]
            want.append(f"{p['colour 1']:.0%} / {p['colour 6']:.0%} / {p['the other colours']:.0%}")
        changes = []
        for reader in ("shipped", "covered"):
            r = table[(table["interface"] == memory) & (table["reader"] == reader)].iloc[0]
            want.append(f"{r['first_success']:.0%} {r['first_ci']} · {r['colour_6_solved']} of 3")
            changes.append(str(r["colour_6_answer_changes"]))
        want.append(" → ".join(changes))
        assert cells == want, memory
