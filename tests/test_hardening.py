"""Hostile and careless input: every case gets a clear refusal and loses nothing (docs/guarantees.md)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import msgpack
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import toy  # noqa: F401 - registers the toy suite
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from memarena.errors import CorruptResult, UnsafePath, UsageError
from memarena.run import interventions, results
from memarena.run.plan import MAX_PLANNED_EPISODES, make_plan
from memarena.run.runner import RunConfig, prepare, run

MEMARENA = [sys.executable, "-m", "memarena"]
TOY = ["--plugin", "toy", "--suite", "toy", "--policy", "toy-last", "--actor", "toy-oracle", "--tasks", "cue"]


def cli(*args: str, cwd: Path | None = None, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([*MEMARENA, *args], capture_output=True, text=True, cwd=cwd, timeout=300,
                          env={**os.environ, **(env or {})})


def one_line_error(res: subprocess.CompletedProcess) -> None:
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert "Traceback" not in res.stderr and res.stderr.strip().startswith("error:"), res.stderr


def toy_run(tmp_path: Path, **kw) -> Path:
    cfg = RunConfig(suite="toy", policy="toy-last", actor="toy-oracle", tasks=("cue",), output=tmp_path / "runs",
                    plugins=("toy",), **kw)
    return run(cfg).run_dir


def rewrite_row(path: Path, dest: Path | None = None, **changes) -> Path:
    """The row file at ``path`` with columns replaced (types as given), written to ``dest``."""
    table = pq.read_table(path)
    for name, value in changes.items():
        i = table.schema.get_field_index(name)
        table = table.set_column(i, name, pa.array([value]))
    pq.write_table(table, dest or path)
    return dest or path


# -- paths ------------------------------------------------------------------------------------------

def test_containment_refuses_absolute_paths_dotdot_and_links_out(tmp_path):
    assert results.contained(tmp_path, "videos/a.mp4") == tmp_path / "videos" / "a.mp4"
    for bad in ("../x", "/etc/passwd", "videos/../../x", ""):
        with pytest.raises(UnsafePath):
            results.contained(tmp_path, bad)
    (tmp_path / "link").symlink_to("/tmp")
    with pytest.raises(UnsafePath):
        results.contained(tmp_path, "link/x")


def test_merge_never_reads_or_writes_outside_the_shard_and_the_output(tmp_path):
    run_dir = toy_run(tmp_path)
    secret = tmp_path / "secret.txt"
    secret.write_text("not yours")
    for f in results.episodes_dir(run_dir).glob("*.parquet"):
        rewrite_row(f, video_path="../../secret.txt", video_sha256="x")
    out = tmp_path / "merged"
    res = cli("merge", str(run_dir), "--output", str(out))
    assert res.returncode == 0, res.stderr
    assert "(no '..', not absolute); video not copied" in " ".join(res.stderr.split())
    assert sorted(p.name for p in out.iterdir()) == ["episodes", "manifest.json"]  # no video was copied in
    assert sorted(p.name for p in tmp_path.iterdir()) == ["merged", "runs", "secret.txt"]  # nor written out
    assert secret.read_text() == "not yours"


@pytest.mark.parametrize("name", ["../escape", "/tmp/absolute-run", "a/b", ".."])
def test_a_run_name_that_leaves_the_output_is_refused_before_anything_is_written(tmp_path, name):
    res = cli("run", *TOY, "--episodes", "1", "--output", str(tmp_path / "out"), "--run-name", name)
    one_line_error(res)
    assert not (tmp_path / "out").exists() and not (tmp_path / "escape").exists()
    assert not Path("/tmp/absolute-run").exists()


# -- rows -------------------------------------------------------------------------------------------

def test_a_row_whose_success_is_a_string_is_refused_not_counted(tmp_path):
    run_dir = toy_run(tmp_path, episodes=2)
    files = sorted(results.episodes_dir(run_dir).glob("*.parquet"))
    rewrite_row(files[0], success="False")
    with pytest.raises(CorruptResult, match="success is string, expected bool"):
        results.read_row_file(files[0])
    loaded = results.load_runs([run_dir])
    assert len(loaded.rows) == 1 and any(files[0].name in p for p in loaded.problems)
    res = cli("report", str(run_dir), "--output", str(tmp_path / "rep"))
    assert res.returncode == 1 and files[0].name in res.stderr


def test_a_row_saved_under_another_episodes_name_is_moved_aside_and_its_episode_runs_again(tmp_path):
    run_dir = toy_run(tmp_path, episodes=2)
    first, second = sorted(results.episodes_dir(run_dir).glob("*.parquet"))
    second.write_bytes(first.read_bytes())  # episode 0's row under episode 1's name
    with pytest.raises(CorruptResult, match="do not match its file name"):
        results.read_row_file(second)
    again = run(RunConfig(suite="toy", policy="toy-last", actor="toy-oracle", tasks=("cue",), episodes=2,
                          output=tmp_path / "runs", plugins=("toy",), resume=True))
    assert again.ran == 1 and second.with_suffix(".parquet.corrupt").exists()
    rows = results.load_runs([run_dir]).rows
    assert sorted(rows["episode_id"]) == [first.stem, second.stem]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=2048))
def test_the_row_reader_refuses_any_bytes_with_corrupt_result(tmp_path, data):
    path = tmp_path / "x__00000__1.parquet"
    path.write_bytes(data)
    try:
        results.read_row_file(path)
    except CorruptResult:
        return
    raise AssertionError("random bytes were read as a row")


# -- input files and plans --------------------------------------------------------------------------

@pytest.mark.parametrize("content", [b"not a zip at all", "wrong-shape", "wrong-dtype"])
def test_a_bad_donor_file_is_refused_at_planning_with_exit_2(tmp_path, content):
    donor = tmp_path / "donor.npz"
    if content == "wrong-shape":
        np.savez(donor, frames=np.zeros((4, 4), np.uint8))
    elif content == "wrong-dtype":
        np.savez(donor, frames=np.zeros((2, 4, 4, 3), np.float32))
    else:
        donor.write_bytes(content)
    res = cli("run", *TOY, "--episodes", "1", "--intervene", f"replace:0-1s@{donor}", "--output", str(tmp_path / "out"))
    one_line_error(res)
    assert "donor" in res.stderr and not (tmp_path / "out").exists()


def test_a_huge_episode_count_with_a_small_limit_plans_only_the_limit():
    card = toy.CARD
    plan = make_plan(card, ("cue",), episodes=1_000_000_000, limit=2)
    assert len(plan.keys) == 2
    with pytest.raises(UsageError, match="more than"):
        make_plan(card, ("cue",), episodes=MAX_PLANNED_EPISODES + 1)


@settings(max_examples=200, deadline=None)
@given(spec=st.text(max_size=40))
def test_the_intervention_parser_accepts_or_refuses_with_a_usage_error(spec):
    try:
        parsed = interventions.parse(spec)
    except UsageError:
        return
    assert interventions.parse(str(parsed)) == parsed or str(interventions.parse(str(parsed))) == str(parsed)


# -- the command line -------------------------------------------------------------------------------

def test_wrong_types_in_a_config_file_are_one_line_errors(tmp_path):
    conf = tmp_path / "run.yaml"
    conf.write_text("suite: toy\nplugins: [toy]\npolicy: toy-last\nepisodes: many\n")
    res = cli("run", "--config", str(conf), "--output", str(tmp_path / "out"))
    one_line_error(res)
    assert "'episodes' must be a whole number" in res.stderr
    conf.write_text("suite: toy\nplugins: [toy]\npolicy: toy-last\nactor: toy-oracle\ntasks: [cue]\n"
                    "memory_options:\nepisodes: 1\n")  # an empty value keeps the default
    assert cli("run", "--config", str(conf), "--output", str(tmp_path / "out")).returncode == 0


def test_a_plugin_that_raises_is_a_one_line_error(tmp_path):
    (tmp_path / "broken_plugin.py").write_text("raise RuntimeError('half-written plugin')\n")
    res = cli("ls", "suites", "--plugin", "broken_plugin", env={"PYTHONPATH": f"{tmp_path}:{os.environ.get('PYTHONPATH', '')}"})
    one_line_error(res)
    assert "half-written plugin" in res.stderr


def test_out_of_range_ports_missing_report_paths_and_unreachable_servers_are_one_line_errors(tmp_path):
    one_line_error(cli("serve", "--actor", "zero", "--suite", "toy", "--plugin", "toy", "--port", "70000"))
    res = cli("report", str(tmp_path / "nope"), "--output", str(tmp_path / "rep"))
    one_line_error(res)
    assert "no such run directory" in res.stderr
    with __import__("socket").socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    res = cli("run", *TOY[:-4], "--actor", "remote", "--url", f"ws://127.0.0.1:{port}", "--actor-option",
              "connect_timeout_s=2", "--episodes", "1", "--output", str(tmp_path / "out"))
    one_line_error(res)
    assert "cannot connect" in res.stderr and not (tmp_path / "out").exists()


def test_merging_into_one_of_the_inputs_is_refused_and_a_conflict_fails(tmp_path):
    a = toy_run(tmp_path)
    b = run(RunConfig(suite="toy", policy="toy-last", actor="toy-oracle", tasks=("cue",), output=tmp_path / "other",
                      plugins=("toy",))).run_dir
    before = (a / "manifest.json").read_text()
    one_line_error(cli("merge", str(a), str(b), "--output", str(a)))
    assert (a / "manifest.json").read_text() == before
    row = next(results.episodes_dir(b).glob("*.parquet"))
    rewrite_row(row, steps=99)
    res = cli("merge", str(a), str(b), "--output", str(tmp_path / "merged"))
    assert res.returncode == 1 and "conflict" in res.stderr


# -- the wire decoder -------------------------------------------------------------------------------

@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=4096))
def test_the_wire_decoder_refuses_any_bytes_with_a_wire_error(data):
    from memarena.remote import wire

    try:
        wire.unpack(data)
    except wire.WireError:
        pass


def test_many_small_maps_cannot_make_the_decoder_allocate_far_more_than_the_message():
    import tracemalloc

    from memarena.remote import wire

    data = msgpack.packb([[{} for _ in range(1000)] for _ in range(4000)])  # 4 MB of empty maps
    tracemalloc.start()
    with pytest.raises(wire.WireError, match="maps and arrays"):
        wire.unpack(data)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 50 * len(data)  # without the budget: ~600 MB


def test_a_corrupt_row_that_cannot_be_moved_aside_stops_the_resume_with_its_name(tmp_path, monkeypatch):
    run_dir = toy_run(tmp_path, episodes=2)
    row = sorted(results.episodes_dir(run_dir).glob("*.parquet"))[0]
    row.write_bytes(b"junk")

    def refuse(self, target):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "rename", refuse)
    with pytest.raises(results.ResultsWriteError, match="cannot be moved aside"):
        prepare(RunConfig(suite="toy", policy="toy-last", actor="toy-oracle", tasks=("cue",), episodes=2,
                          output=tmp_path / "runs", plugins=("toy",), resume=True))


def test_a_misspelt_memory_or_a_missing_checkpoint_in_probe_is_a_one_line_error(tmp_path):
    res = cli("probe", "--suite", "mikasa-long", "--memory", "recurent")
    one_line_error(res)
    assert "Did you mean 'recurrent'" in res.stderr
    res = cli("probe", "--suite", "mikasa-long", "--memory", "native", "--checkpoint", str(tmp_path / "nope.pt"))
    one_line_error(res)
    assert "no reader checkpoint" in res.stderr and "memarena train" in res.stderr
