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

from memarena.errors import CorruptResult, MemarenaError, UnsafePath, UsageError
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


def said(res: subprocess.CompletedProcess) -> str:
    """What a command wrote to stderr, as one line (the console folds long lines)."""
    return " ".join(res.stderr.split())


def flat(res: subprocess.CompletedProcess) -> str:
    """stderr with the console's folds undone, for file names folded inside a word."""
    return res.stderr.replace("\n", "")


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


# -- manifests: one validated reader ----------------------------------------------------------------

BAD_MANIFESTS = {
    "an array": b"[1, 2, 3]",
    "a number": b"42",
    "planned as text": b'{"planned": "abc"}',
    "a planned key without task": b'{"planned": [{"suite": "toy", "episode_index": 0, "seed": 1000}]}',
    "not UTF-8": b'{"planned": [], "run_id": "\xff\xfe"}',
    "a directory": None,
}


@pytest.mark.parametrize("what", sorted(BAD_MANIFESTS))
def test_a_manifest_that_is_not_a_run_manifest_is_named_in_report_and_merge_never_a_traceback(tmp_path, what):
    run_dir = toy_run(tmp_path, episodes=2)
    manifest = run_dir / "manifest.json"
    manifest.unlink()
    if BAD_MANIFESTS[what] is None:
        manifest.mkdir()
    else:
        manifest.write_bytes(BAD_MANIFESTS[what])
    with pytest.raises(CorruptResult, match="manifest"):
        results.read_manifest(run_dir)
    loaded = results.load_runs([run_dir])  # beside rows it is named, and the rows are kept
    assert len(loaded.rows) == 2 and any("manifest.json" in p for p in loaded.problems), loaded.problems
    res = cli("report", str(run_dir), "--output", str(tmp_path / "rep"))
    assert res.returncode == 1 and "manifest.json" in flat(res) and "Traceback" not in res.stderr, res.stderr
    res = cli("merge", str(run_dir), "--output", str(tmp_path / "merged"))
    one_line_error(res)
    assert "manifest.json" in flat(res) and not (tmp_path / "merged").exists()


# -- a run's identity -------------------------------------------------------------------------------

def toy_config(tmp_path: Path, **kw) -> RunConfig:
    base = dict(suite="toy", policy="toy-last", actor="toy-oracle", tasks=("cue",), output=tmp_path / "runs",
                plugins=("toy",), episodes=2)
    return RunConfig(**(base | kw))


def test_resume_after_the_checkpoint_at_the_same_path_changed_is_refused(tmp_path):
    weights = tmp_path / "weights.bin"
    weights.write_bytes(b"first training")
    args = [*TOY[:-4], "--actor", "toy-weights", "--actor-option", f"checkpoint={weights}", "--tasks", "cue",
            "--episodes", "2", "--output", str(tmp_path / "runs"), "--run-name", "r"]
    assert cli("run", *args).returncode == 0
    rows = results.load_runs([tmp_path / "runs" / "r"]).rows
    assert set(rows["checkpoint_sha256"]) == {__import__("hashlib").sha256(b"first training").hexdigest()}
    sorted(results.episodes_dir(tmp_path / "runs" / "r").glob("*.parquet"))[1].unlink()  # as if interrupted
    weights.write_bytes(b"retrained, same path")
    res = cli("run", *args, "--resume")
    one_line_error(res)
    assert "another actor checkpoint" in said(res) and "two readers" in said(res)
    assert len(list(results.episodes_dir(tmp_path / "runs" / "r").glob("*.parquet"))) == 1  # nothing written
    weights.write_bytes(b"first training")  # the file restored: the run goes on
    assert cli("run", *args, "--resume").returncode == 0
    assert len(results.load_runs([tmp_path / "runs" / "r"]).rows) == 2


def test_a_row_of_another_model_copied_into_a_run_is_refused_by_readers_and_rerun_on_resume(tmp_path):
    a = run(toy_config(tmp_path, model="model-a")).run_dir
    b = run(toy_config(tmp_path, model="model-b")).run_dir
    first, second = sorted(results.episodes_dir(a).glob("*.parquet"))
    second.write_bytes((results.episodes_dir(b) / second.name).read_bytes())  # model B's row in run A
    loaded = results.load_runs([a])
    assert loaded.rows["model"].tolist() == ["model-a"]
    assert any(second.name in p and "another configuration" in p for p in loaded.problems), loaded.problems
    again = run(toy_config(tmp_path, model="model-a", resume=True))
    assert again.ran == 1 and second.with_suffix(".parquet.corrupt").exists()
    assert results.load_runs([a]).rows["model"].tolist() == ["model-a", "model-a"]


def test_a_row_the_run_never_planned_is_refused_not_loaded(tmp_path):
    run_dir = run(toy_config(tmp_path)).run_dir
    row = results.read_row_file(next(results.episodes_dir(run_dir).glob("*.parquet"))).iloc[0]
    key = __import__("memarena.episode", fromlist=["EpisodeKey"]).EpisodeKey("toy", "cue", 99, 1099)
    extra = results.EpisodeRow(**{k: v for k, v in row.to_dict().items()} | dict(
        episode_index=99, seed=1099, episode_id=key.id))
    results.write_row(run_dir, extra)
    loaded = results.load_runs([run_dir])
    assert len(loaded.rows) == 2 and any("not in the plan" in p for p in loaded.problems)
    res = cli("report", str(run_dir), "--output", str(tmp_path / "rep"))
    assert res.returncode == 1 and key.id in flat(res)


def test_merge_refuses_the_rows_of_a_shard_whose_manifest_was_copied_from_another_configuration(tmp_path):
    shard0 = run(toy_config(tmp_path, model="model-a", shard_id=0, num_shards=2)).run_dir
    shard1 = run(toy_config(tmp_path, model="model-b", shard_id=1, num_shards=2)).run_dir
    twin = prepare(toy_config(tmp_path / "twin", model="model-a", shard_id=1, num_shards=2)).run_dir
    (shard1 / "manifest.json").write_bytes((twin / "manifest.json").read_bytes())  # model A's manifest over B's rows
    res = cli("merge", str(shard0), str(shard1), "--output", str(tmp_path / "merged"))
    assert res.returncode == 1 and "another configuration" in said(res) and "missing 1 episodes" in res.stdout
    merged = results.load_runs([tmp_path / "merged"]).rows
    assert merged["model"].tolist() == ["model-a"]


def test_a_second_writer_is_refused_while_a_run_writes_and_its_temporary_files_are_left_alone(tmp_path):
    out = tmp_path / "runs"
    args = [*TOY[:-4], "--actor", "random", "--tasks", "sleepy", "--episodes", "6", "--workers", "1", "--output",
            str(out), "--run-name", "busy"]
    writer = subprocess.Popen([*MEMARENA, "run", *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                              env={**os.environ, "TOY_SLEEP": "3"})  # 9 s an episode: it outlasts the checks
    try:
        episodes = out / "busy" / "episodes"
        deadline = __import__("time").monotonic() + 120
        while not list(episodes.glob("*.parquet")):  # the writer is under way
            assert writer.poll() is None and __import__("time").monotonic() < deadline, writer.stderr.read()
            __import__("time").sleep(0.2)
        pending = episodes / ".sleepy__00005__1005.parquet.pending.tmp"  # as a live writer's half-written row
        pending.write_bytes(b"half")
        for extra in (["--resume"], []):
            res = cli("run", *args, *extra)
            one_line_error(res)
            assert "is being written by memarena (pid" in said(res)
            assert pending.exists() and writer.poll() is None
        assert writer.wait(timeout=120) == 0, writer.stderr.read()
    finally:
        writer.kill()
    assert len(results.load_runs([out / "busy"]).rows) == 6 and not (out / "busy" / ".lock").exists()
    with results.writer_lock(tmp_path / "merged"):  # and a merge into a directory being written, the same way
        res = cli("merge", str(out / "busy"), "--output", str(tmp_path / "merged"))
    one_line_error(res)
    assert "is being written by memarena (pid" in said(res)


# -- inputs: checkpoints and actor options ----------------------------------------------------------

def _checkpoint_file(tmp_path: Path, kind: str) -> str:
    import torch

    from memarena.checkpoints import DIR

    path = tmp_path / f"{kind}.pt"
    if kind == "text":
        path.write_text("these are not weights\n")
    elif kind == "truncated":
        path.write_bytes((DIR / "mikasa-native.pt").read_bytes()[:5000])
    elif kind == "list":
        torch.save([1, 2, 3], path)
    elif kind == "tensor":
        torch.save(torch.zeros(3), path)
    elif kind == "no-reader-config":
        state = torch.load(DIR / "mikasa-native.pt", weights_only=True)
        torch.save({k: v for k, v in state.items() if k != "reader_config"}, path)
    else:
        return kind  # a value YAML reads as something other than a path
    return str(path)


CHECKPOINTS = {"text": "not a checkpoint torch can read", "truncated": "not a checkpoint torch can read",
               "list": "holds list", "tensor": "holds Tensor", "no-reader-config": "'reader_config' is missing",
               "yes": "must be a file path, got True", "0x10": "must be a file path, got 16",
               "[a,b]": "must be a file path, got ['a', 'b']"}


@pytest.mark.parametrize("kind", list(CHECKPOINTS))
def test_a_checkpoint_of_the_wrong_shape_is_refused_at_planning_and_nothing_is_written(tmp_path, kind):
    from memarena.cli.options import parse_pairs

    value = _checkpoint_file(tmp_path, kind)
    options = parse_pairs([f"checkpoint={value}"])  # as --actor-option checkpoint=... gives it
    with pytest.raises(UsageError, match=CHECKPOINTS[kind].replace("[", r"\[").replace("]", r"\]")):
        prepare(RunConfig(suite="mikasa", tasks=("RememberColor3-VLA-v0",), episodes=1, actor_options=options,
                          output=tmp_path / "out"))
    assert not (tmp_path / "out").exists()


def test_a_bad_checkpoint_on_the_command_line_is_one_line_and_exit_2(tmp_path):
    for value in (_checkpoint_file(tmp_path, "text"), "yes"):
        res = cli("run", "--suite", "mikasa", "--tasks", "RememberColor3-VLA-v0", "--episodes", "1", "--actor-option",
                  f"checkpoint={value}", "--output", str(tmp_path / "out"))
        one_line_error(res)
        assert not (tmp_path / "out").exists()
    res = cli("run", "--suite", "mikasa", "--policy", "compression", "--tasks", "RememberColor3-VLA-v0", "--episodes", "1",
              "--memory-option", "checkpoint=mikasa-native.pt", "--output", str(tmp_path / "out"))
    one_line_error(res)
    assert "holds no weights of this Compressor" in said(res) and not (tmp_path / "out").exists()


@pytest.mark.parametrize("actor", ["toy-oracle", "random"])
def test_an_option_an_actor_does_not_take_is_refused_before_the_manifest_is_written(tmp_path, actor):
    res = cli("run", *TOY[:-4], "--actor", actor, "--tasks", "cue", "--episodes", "1", "--actor-option", "bogus=1",
              "--output", str(tmp_path / "out"))
    one_line_error(res)
    assert f"actor {actor!r} does not take option(s) 'bogus'; it takes none" in said(res)
    assert not (tmp_path / "out").exists()


def test_actor_base_takes_only_the_options_a_subclass_declares():
    from memarena.actor import ActorBase, accepted_options
    from memarena.registry import ACTORS

    class Tuned(ActorBase):
        def __init__(self, suite, temperature: float = 1.0, **options):
            super().__init__(suite, **options)

    assert accepted_options(ACTORS.get("zero")) == () and accepted_options(Tuned) == ("temperature",)
    assert accepted_options(ACTORS.get("reference")) == ("checkpoint", "memory", "latent", "plan_steps", "streaming")
    Tuned(toy.SUITE, temperature=0.5)
    with pytest.raises(UsageError, match="'top_k'; it takes temperature"):
        Tuned(toy.SUITE, temperature=0.5, top_k=3)


# -- inputs: collect, train, probe ------------------------------------------------------------------

def _episode_file(tmp_path: Path, kind: str) -> Path:
    from memarena.checkpoints import DIR

    src = next((DIR / "probe" / "mikasa").glob("RememberColor3*.npz"))
    path = tmp_path / "data" / src.name
    path.parent.mkdir(parents=True, exist_ok=True)
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    if kind == "object-arrays":
        arrays["latent"] = np.array([{"x": 1}] * len(arrays["latent"]), dtype=object)
    elif kind == "no-meta":
        arrays.pop("meta")
    elif kind == "meta-not-json":
        arrays["meta"] = np.asarray("{not json")
    if kind == "not-a-zip":
        path.write_bytes(b"recorded on a bad day, not an archive")
    else:
        np.savez(path, **arrays)  # numpy pickles object arrays into the file
    return path.parent


@pytest.mark.parametrize("kind,message", [("object-arrays", "Object arrays cannot be loaded"),
                                          ("not-a-zip", "not a .npz archive"), ("no-meta", "no meta"),
                                          ("meta-not-json", "meta is not JSON")])
def test_a_recording_that_is_not_an_episode_is_a_one_line_error_in_probe_and_train(tmp_path, kind, message):
    data = _episode_file(tmp_path, kind)
    for command in (["probe", "--suite", "mikasa", "--memory", "native", "--data", str(data)],
                    ["train", "--suite", "mikasa", "--memory", "native", "--data", str(data), "--steps", "1",
                     "--output", str(tmp_path / "out.pt")]):
        res = cli(*command)
        one_line_error(res)
        assert message in said(res) and "not a recorded episode" in said(res)
    assert not (tmp_path / "out.pt").exists()


def test_training_arguments_out_of_range_are_one_line_errors_and_nothing_is_trained(tmp_path):
    probe_set = Path(__file__).resolve().parents[1] / "memarena" / "checkpoints" / "probe" / "mikasa"
    (tmp_path / "existing").mkdir()
    train = ["train", "--suite", "mikasa", "--memory", "native", "--data", str(probe_set)]
    cases = [
        ([*train, "--steps", "-5", "--output", str(tmp_path / "a.pt")], "--steps must be a whole number >= 1"),
        ([*train, "--episodes-per-step", "0", "--output", str(tmp_path / "a.pt")], "--episodes-per-step must be"),
        ([*train, "--output", str(tmp_path / "existing")], "is a directory"),
        (["train", "--suite", "libero", "--memory", "native", "--data", str(probe_set), "--output", str(tmp_path / "a.pt")],
         "was recorded on suite 'mikasa'"),
        (["train", "--memory", "native", "--data", str(tmp_path / "nope"), "--output", str(tmp_path / "a.pt")],
         "no such file or directory"),
        (["probe", "--memory", "native", "--data", str(tmp_path / "nope")], "no such file or directory"),
    ]
    for args, message in cases:
        res = cli(*args)
        one_line_error(res)
        assert message in said(res), (args, res.stderr)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["existing"] and not list((tmp_path / "existing").iterdir())


def test_collect_arguments_out_of_range_are_one_line_errors_and_nothing_is_recorded(tmp_path):
    (tmp_path / "file").write_text("x")
    collect = ["collect", "--suite", "mikasa", "--tasks", "RememberColor3-VLA-v0"]
    cases = [
        ([*collect, "--episodes", "-1", "--output", str(tmp_path / "a")], "--episodes must be at least 1"),
        ([*collect, "--episodes", "1", "--output", str(tmp_path / "file")], "is a file"),
        ([*collect, "--episodes", "1", "--motion", "oracle=abc", "--output", str(tmp_path / "a")], "must be a number"),
        ([*collect, "--episodes", "1", "--motion", "orcale=1", "--output", str(tmp_path / "a")], "Did you mean 'oracle'"),
        ([*collect, "--episodes", "1", "--seed-start", "-5", "--output", str(tmp_path / "a")], "--seed-start must be"),
        ([*collect, "--episodes", "1", "--cover", "-1", "--output", str(tmp_path / "a")], "--cover must be a whole number"),
    ]
    for args, message in cases:
        res = cli(*args)
        one_line_error(res)
        assert message in said(res), (args, res.stderr)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


# -- inputs: configuration --------------------------------------------------------------------------

def test_a_yaml_alias_bomb_is_refused_before_it_expands(tmp_path):
    levels = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"] + [
        f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 9)]
    conf = tmp_path / "bomb.yaml"
    conf.write_text("suite: toy\nplugins: [toy]\npolicy: toy-last\nactor: toy-oracle\nactor_options:\n  "
                    + "\n  ".join(levels) + "\n")
    assert conf.stat().st_size < 1000  # 9^9 leaves once expanded
    started = __import__("time").monotonic()
    res = cli("run", "--config", str(conf), "--output", str(tmp_path / "out"))
    one_line_error(res)
    assert "expands to more than 100,000 values" in said(res) and __import__("time").monotonic() - started < 60
    res = cli("run", *TOY, "--actor-option", "x=[&a [1, *a]]", "--output", str(tmp_path / "out"))
    one_line_error(res)
    assert "refers to itself" in said(res)
    one_line_error(cli("validate", "--config", str(conf)))
    assert not (tmp_path / "out").exists()


def test_a_config_that_is_not_utf8_is_a_one_line_error(tmp_path):
    conf = tmp_path / "latin1.yaml"
    conf.write_bytes("suite: toy\nmodel: caf\xe9\n".encode("latin-1"))
    for command in ("run", "validate"):
        res = cli(command, "--config", str(conf))
        one_line_error(res)
        assert "not UTF-8" in said(res)


@pytest.mark.parametrize("value,message", [("yes", "must be a number, got bool"), (".inf", "positive finite"),
                                           ("1e308", "holds more than 1,000,000 frames"), ("nan", "positive finite")])
def test_a_memory_option_that_is_not_a_finite_number_is_refused(tmp_path, value, message):
    res = cli("run", *TOY, "--memory-option", f"T_w={value}", "--output", str(tmp_path / "out"))
    one_line_error(res)
    assert message in said(res) and not (tmp_path / "out").exists()


def test_a_run_name_too_long_for_a_file_name_is_refused(tmp_path):
    res = cli("run", *TOY, "--run-name", "r" * 300, "--output", str(tmp_path / "out"))
    one_line_error(res)
    assert "at most 128 characters, got 300" in said(res) and not (tmp_path / "out").exists()


# -- one run per episode, refusals that leave nothing behind, one config validator -------------------

def _serve(*args: str) -> tuple[subprocess.Popen, str]:
    """``memarena serve`` on a free loopback port; its process and URL once it listens."""
    import re
    import time

    proc = subprocess.Popen([*MEMARENA, "serve", *args, "--port", "0", "--plugin", "toy"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    deadline, seen = time.monotonic() + 120, []
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        seen.append(line)
        found = re.search(r"listening on (ws://\S+)", line)
        if found:
            return proc, found.group(1)
        if not line and proc.poll() is not None:
            break
    proc.kill()
    raise AssertionError(f"server did not start: {seen}")


def test_a_served_model_retrained_under_one_name_is_named_not_dropped_in_silence(tmp_path):
    """Served rows record no checkpoint hash, so two servings of one model name share a report column;
    the second, whose outcomes differ, is refused by name, in the loader and in the report."""
    runs = tmp_path / "runs"
    for name, actor in (("monday", "toy-oracle"), ("tuesday", "zero")):  # the model "retrained" overnight
        server, url = _serve("--actor", actor, "--suite", "toy", "--model", "toy-model")
        try:
            run(RunConfig(suite="toy", policy="toy-last", actor="remote", actor_options={"url": url}, tasks=("cue",),
                          episodes=2, output=runs, run_name=name, plugins=("toy",), workers=1))
        finally:
            server.kill()
    both = results.load_runs([runs])
    assert set(both.rows["model"]) == {"toy-model"} and set(both.rows["checkpoint_sha256"]) == {""}
    assert both.rows["run_id"].tolist() == ["monday", "monday"]
    assert any("tuesday" in p and "monday" in p and "different outcomes" in p for p in both.problems), both.problems
    with pytest.warns(UserWarning, match="tuesday"):
        assert len(results.load_rows(runs)) == 2
    res = cli("report", str(runs), "--output", str(tmp_path / "rep"))
    assert res.returncode == 1 and "--model NAME" in said(res)


def test_one_configuration_run_under_two_names_is_counted_once_and_said(tmp_path):
    a = run(toy_config(tmp_path, run_name="first")).run_dir
    b = run(toy_config(tmp_path, run_name="second")).run_dir
    loaded = results.load_runs([a.parent])
    assert len(loaded.rows) == 2 and not loaded.problems
    assert any(str(b) in w and "counted once" in w for w in loaded.warnings), loaded.warnings


def test_a_run_refused_after_planning_leaves_no_directory(tmp_path):
    out = tmp_path / "out"
    res = cli("run", "--suite", "libero", "--actor", "oracle", "--episodes", "1", "--output", str(out))
    one_line_error(res)
    assert "no oracle actor for suite 'libero'" in said(res) and not out.exists()
    res = cli("run", "--suite", "mikasa", "--tasks", "RememberColor3-VLA-v0", "--episodes", "1", "--url",
              "ws://127.0.0.1:9", "--output", str(out))
    one_line_error(res)
    assert "--actor remote" in said(res) and "--actor openpi" in said(res) and not out.exists()


def test_a_run_whose_workers_cannot_start_removes_the_directory_it_made(tmp_path):
    with pytest.raises(MemarenaError, match="does not fit in a worker"):
        run(toy_config(tmp_path, actor="toy-no-worker", workers=2, output=tmp_path / "a" / "b"))
    assert not (tmp_path / "a").exists()


@pytest.mark.parametrize("line,message", [("episode: 1", "unknown key 'episode'; did you mean 'episodes'"),
                                          ('episodes: "one"', "'episodes' must be a whole number"),
                                          ("intervene: mask:0-1s", "the option --intervene is the key 'intervention'")])
def test_validate_and_run_refuse_a_config_with_one_validator(tmp_path, line, message):
    conf = tmp_path / "run.yaml"
    conf.write_text(f"suite: toy\nplugins: [toy]\npolicy: toy-last\nactor: toy-oracle\n{line}\n")
    for command in ("validate", "run"):
        res = cli(command, "--config", str(conf), *(["--output", str(tmp_path / "out")] if command == "run" else []))
        one_line_error(res)
        assert message in said(res), (command, res.stderr)
    assert not (tmp_path / "out").exists()
