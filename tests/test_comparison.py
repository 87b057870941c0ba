"""Producing the stored controlled comparison (``memarena.reference.comparison``): which rows a
re-run replaces and which it keeps. The runs themselves are the real runner's; here they are stood
in for, since what is tested is the bookkeeping."""

from __future__ import annotations

import numpy as np


def test_reproducing_some_rows_keeps_the_stored_runs_of_the_others(tmp_path, monkeypatch):
    """``reproduce(..., keep=True)`` re-runs only the rows it names: the stored rows of every other
    interface stay as they were, the re-run ones are replaced (their first answers from ``info``), also
    when the re-run reads another folder of readers and so has another run name."""
    import pandas as pd

    from memarena.reference import comparison
    from memarena.run import results

    cols = list(comparison.RUN_COLUMNS)
    stored = pd.DataFrame([{c: None for c in cols} | {"run_id": f"comparison-{label}", "policy": label, "actor": "reference",
                                                       "task": "T", "episode_index": i, "success": True, "steps": 10,
                                                       "answer_changes": 0.0,
                                                       "checkpoint_sha256": "" if label == "ceiling" else "ab" * 32}
                           for label in ("ceiling", "recurrent") for i in range(2)])
    stored.to_csv(tmp_path / "runs.csv", index=False)
    fresh = stored[stored["policy"] == "recurrent"].drop(columns="answer_changes").assign(
        run_id="comparison-recurrent-readers", checkpoint_sha256="cd" * 32, success=False, steps=99,
        info=['{"actor": {"answer_changes": 3}}', "{}"])
    monkeypatch.setattr(comparison, "run_rows", lambda labels, *a, **k: [tmp_path / "run"])
    monkeypatch.setattr(results, "load_runs", lambda dirs: type("Loaded", (), {"rows": fresh})())
    monkeypatch.setattr(comparison, "probe_rows", lambda data, suite, **k: pd.DataFrame({"memory": ["recurrent"]}))
    comparison.reproduce("mikasa", ["recurrent"], ("T",), 2, tmp_path, tmp_path, keep=True, log=lambda m: None)
    out = pd.read_csv(tmp_path / "runs.csv")
    assert len(out) == 4
    kept = out[out["policy"] == "ceiling"]
    assert kept["success"].all() and (kept["steps"] == 10).all()
    redone = out[out["policy"] == "recurrent"].sort_values("episode_index")
    assert (~redone["success"]).all() and (redone["steps"] == 99).all()
    assert (redone["run_id"] == "comparison-recurrent-readers").all()
    assert redone["answer_changes"].iloc[0] == 3 and np.isnan(redone["answer_changes"].iloc[1])


def test_rows_that_read_no_checkpoint_can_be_added_without_replaying_the_probes(tmp_path, monkeypatch):
    """``probes=False`` keeps the stored probe table byte for byte (no probe set is replayed), and with no
    stored table to keep it refuses before a single episode runs."""
    import pandas as pd
    import pytest

    from memarena.reference import comparison
    from memarena.run import results

    ran = []
    monkeypatch.setattr(comparison, "run_rows", lambda labels, *a, **k: ran.append(labels) or [tmp_path / "run"])
    with pytest.raises(FileNotFoundError, match="probe.csv"):
        comparison.reproduce("mikasa", ["ceiling"], ("T",), 2, tmp_path, tmp_path, probes=False, log=lambda m: None)
    assert ran == []

    stored_probe = b"memory,task,chance\nnative,T,0.001984126984126984\n"  # a float CSV round-trips inexactly
    (tmp_path / "probe.csv").write_bytes(stored_probe)
    fresh = pd.DataFrame([{c: None for c in comparison.RUN_COLUMNS} | {"run_id": "comparison-ceiling", "policy": "ceiling",
                                                                       "actor": "reference", "task": "T",
                                                                       "episode_index": 0, "info": "{}"}])
    monkeypatch.setattr(results, "load_runs", lambda dirs: type("Loaded", (), {"rows": fresh})())
    monkeypatch.setattr(comparison, "probe_rows", lambda data, suite, **k: pytest.fail("the probe set was replayed"))
    comparison.reproduce("mikasa", ["ceiling"], ("T",), 1, tmp_path, tmp_path, probes=False, log=lambda m: None)
    assert ran == [["ceiling"]]
    assert (tmp_path / "probe.csv").read_bytes() == stored_probe


def test_tasks_without_a_reader_are_run_by_the_rows_that_read_no_checkpoint_alone(tmp_path, monkeypatch):
    """``readerless_tasks`` go to the oracle and ceiling rows, after the comparison's tasks; a reader's
    row plans the comparison's tasks only, and a task given in both is planned once."""
    from memarena.reference import comparison
    from memarena.run.runner import RunSummary

    planned = {}

    def fake_run(config):
        planned[config.run_name] = config.tasks
        return RunSummary(tmp_path / config.run_name, planned=0)  # a run that ran nothing

    monkeypatch.setattr(comparison, "run", fake_run)
    comparison.run_rows(["ceiling", "native", "oracle"], ("A", "B"), 20, tmp_path, "mikasa-long",
                        readerless_tasks=("C", "A"), log=lambda m: None)
    assert planned == {"comparison-mikasa-long-ceiling-n20": ("A", "B", "C"),
                       "comparison-mikasa-long-native-n20": ("A", "B"),
                       "comparison-mikasa-long-oracle-n20": ("A", "B", "C")}


def test_a_resumed_row_says_what_this_call_ran_apart_from_the_rows_already_there(tmp_path, monkeypatch):
    """A resumed run's summary counts the episodes this call ran; the log line says so, and how many
    rows the run already held, so a finished run does not read as "0/0 successes"."""
    from memarena.reference import comparison
    from memarena.run.runner import RunSummary

    monkeypatch.setattr(comparison, "run", lambda config: RunSummary(tmp_path / config.run_name, planned=40,
                                                                     already_done=38, ran=2, successes=1, counted=2))
    said = []
    comparison.run_rows(["ceiling"], ("A",), 20, tmp_path, "mikasa-long", log=said.append)
    assert said == [f"ceiling: 1/2 successes in the 2 episodes run now (0 errors, 0 infra; 38 already in "
                    f"{tmp_path / 'comparison-mikasa-long-ceiling-n20'})"]


def test_a_folder_of_retrained_readers_is_run_under_its_own_run_names(tmp_path, monkeypatch):
    """``checkpoints=DIR`` points every reader row at the file of the shipped name in DIR (the actor's
    checkpoint, and a learned memory's weights), under run names that end with DIR's name, so its
    rows never resume into the shipped readers' runs; the rows that read no checkpoint are unchanged."""
    from memarena.checkpoints import shipped_checkpoint
    from memarena.reference import comparison
    from memarena.run.runner import RunSummary

    staged = tmp_path / "retrained"
    configs = {}

    def fake_run(config):
        configs[config.run_name] = config
        return RunSummary(tmp_path / config.run_name, planned=0)  # a run that ran nothing

    monkeypatch.setattr(comparison, "run", fake_run)
    comparison.run_rows(["ceiling", "native", "compression"], ("A",), 20, tmp_path, "mikasa-long",
                        checkpoints=staged, log=lambda m: None)
    assert set(configs) == {"comparison-mikasa-long-ceiling-n20", "comparison-mikasa-long-native-n20-retrained",
                            "comparison-mikasa-long-compression-n20-retrained"}
    assert configs["comparison-mikasa-long-ceiling-n20"].actor_options == {"latent": "true"}
    native = configs["comparison-mikasa-long-native-n20-retrained"]
    assert native.actor_options == {"memory": "native", "checkpoint": str(staged / "mikasa-long-native.pt")}
    compression = configs["comparison-mikasa-long-compression-n20-retrained"]
    assert compression.actor_options["checkpoint"] == compression.memory_options["checkpoint"] \
        == str(staged / "mikasa-long-compression.pt")
    shipped = comparison.row_configs("mikasa-long")
    assert shipped["native"]["actor_options"] == {"memory": "native"}
    assert shipped["compression"]["memory_options"] == {"checkpoint": str(shipped_checkpoint("mikasa-long", "compression"))}


def test_a_folder_holding_the_shipped_readers_probes_as_they_do(tmp_path):
    """The probe replay reads the folder's files: copies of the shipped readers give the shipped probe
    rows, on the real held-out episodes."""
    import shutil

    import pandas as pd
    import pytest

    from memarena.checkpoints import DIR, shipped_checkpoint
    from memarena.errors import UsageError
    from memarena.reference import comparison

    staged = tmp_path / "copies"
    staged.mkdir()
    shutil.copy(shipped_checkpoint("mikasa-long", "retrieval"), staged)
    data = [f for task in ("RememberColor3-Long", "SeqOfColors3-Long")  # two of the seven tasks
            for f in sorted((DIR / "probe" / "mikasa-long").glob(f"{task}-*.npz"))]
    got = comparison.probe_rows(data, "mikasa-long", ("retrieval",), ("none",), checkpoints=staged)
    want = comparison.probe_rows(data, "mikasa-long", ("retrieval",), ("none",))
    pd.testing.assert_frame_equal(got, want)
    assert len(got) == 2 and set(got["checkpoint_sha256"]) == {want["checkpoint_sha256"].iloc[0]}
    (staged / "mikasa-long-retrieval.pt").unlink()
    with pytest.raises(UsageError, match="copies/mikasa-long-retrieval.pt"):  # named, not the shipped one read
        comparison.probe_rows(data, "mikasa-long", ("retrieval",), ("none",), checkpoints=staged)
