"""The ``mikasa-long`` suite: long-horizon memory tasks under the paper's minute-scale configuration.

* The card and its memory configuration (pure): the paper's T_w = 60 s, f_v = 2 fps, K = 120,
  stride 10; the memory queries of RememberColor-Long (a colour), SeqOfColors (an ordered list) and
  BunchOfColors (a set), how a read is scored and what chance is.
* The colour executor (pure): it touches the *read* colours in the read order, then the button, holds
  still before the answer phase, and never sees an answer key.
* On the real simulator: every cue of the card's seeds lasts at least one stride (so the f_v = 2 clock
  samples it), the ceiling (the executor with the true latent) solves each family, and a recording
  keeps exactly the sampled and decision steps.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from sims import needs_mikasa

from memarena.episode import EpisodeKey
from memarena.reference.latents import ANSWER_KEYS, latent_for
from memarena.registry import SUITES, load_object

SEQ, BUNCH, RC = "SeqOfColors3-Long-VLA-v0", "BunchOfColors3-Long-VLA-v0", "RememberColor3-Long-VLA-v0"


def test_the_card_is_the_papers_minute_scale_configuration():
    spec = SUITES.get("mikasa-long")
    m = spec.memory
    assert (m.window_s, m.video_fps, m.max_frames, m.stride, m.execute_steps) == (60.0, 2.0, 120, 10, 8)
    assert m.history_camera == SUITES.get("mikasa").memory.history_camera
    names = [t.name for t in spec.card.tasks]
    assert names == ["RememberColor3-Long-VLA-v0", "RememberColor5-Long-VLA-v0", "RememberColor9-Long-VLA-v0",
                     "SeqOfColors3-Long-VLA-v0", "SeqOfColors5-Long-VLA-v0",
                     "BunchOfColors3-Long-VLA-v0", "BunchOfColors5-Long-VLA-v0"]
    assert all(t.episodes >= 20 for t in spec.card.tasks)
    # the whole episode fits in native's window: the interfaces differ by what they keep, not by T_w
    assert max(t.max_steps for t in spec.card.tasks) / m.control_hz <= m.window_s


def test_memory_queries_of_the_long_tasks():
    rc = latent_for(RC)
    assert (rc.kind, rc.n, rc.head) == ("categorical", 3, "colour9")  # shares the short tasks' head
    seq, bunch = latent_for("SeqOfColors5-Long-VLA-v0"), latent_for(BUNCH)
    assert (seq.kind, seq.n, seq.length, seq.head_size) == ("sequence", 9, 5, 45)
    assert (bunch.kind, bunch.n, bunch.length, bunch.head_size) == ("set", 9, 3, 9)
    assert seq.chance == pytest.approx(1 / math.perm(9, 5)) and bunch.chance == pytest.approx(1 / math.comb(9, 3))
    p = {"oracle_info": np.asarray([[7, 2, 4]], np.uint8)}
    assert latent_for(SEQ).value(p).tolist() == [7, 2, 4]
    assert bunch.value(p).tolist() == [2, 4, 7]  # a set: sorted
    assert latent_for(SEQ).correct(np.asarray([7, 2, 4]), np.asarray([7, 2, 4]))
    assert not latent_for(SEQ).correct(np.asarray([2, 7, 4]), np.asarray([7, 2, 4]))  # order matters
    assert bunch.correct(np.asarray([4, 7, 2]), np.asarray([2, 4, 7]))  # order does not


def test_a_heads_output_decodes_to_the_latent():
    seq, bunch = latent_for(SEQ), latent_for(BUNCH)
    logits = np.full((3, 9), -5.0, np.float32)
    logits[0, 7], logits[1, 2], logits[2, 4] = 3.0, 2.0, 1.0
    assert seq.decode(logits.reshape(-1)).tolist() == [7, 2, 4]
    scores = np.zeros(9, np.float32)
    scores[[8, 1, 5]] = [2.0, 3.0, 1.0]
    assert bunch.decode(scores).tolist() == [1, 5, 8]
    rc = latent_for("RememberColor3-Long-VLA-v0")
    assert int(rc.decode(np.asarray([0.0, 1.0, 0.5, 9.0]))) == 1  # restricted to the task's 3 colours


# ---- the colour executor ---------------------------------------------------------------------------


def _colours_privileged(true=(5, 1, 7), touched=(), step=200, cue=60, empty=100) -> dict:
    initial = {str(k): np.array([0.1 * k - 0.4, 0.3, 0.02, 1, 0, 0, 0]) for k in range(9)}
    touched_mask = np.zeros(9, bool)
    touched_mask[list(touched)] = True
    tcp = np.array([0.0, 0.0, 0.2, 0.0, 1.0, 0.0, 0.0])
    return {
        "oracle_info": np.asarray(true), "task_cue": None, "tcp_pose": tcp, "elapsed_steps": step,
        "actors": {f"cube_{k}": p.copy() for k, p in initial.items()},
        "state": {"obj_to_goal_pos": initial[str(true[0])][:3] - tcp[:3], "initial_poses": initial,
                  "next_target_mask": np.eye(9, dtype=bool)[true[0]], "button_pressable": np.asarray(False),
                  "touched_cubes": touched_mask, "button_xy": np.array([-0.1, 0.3]), "button_top_z": np.asarray(0.058),
                  "button_pressed": np.asarray(False), "pending_press": np.asarray(False),
                  "press_start_tcp_z": np.asarray(0.0), "cue_steps_per_env": cue, "empty_steps_per_env": empty},
    }


def _view(task: str, privileged: dict, read) -> dict:
    from memarena.policies.actors.reference import executor_view

    return executor_view(privileged, np.asarray(read), latent_for(task))


def test_colour_executor_goes_to_the_next_read_colour_in_the_read_order():
    p = _colours_privileged(true=(5, 1, 7))
    touch = np.array([0.0, 0.0, 0.025])
    tcp = p["tcp_pose"][:3]
    view = _view(SEQ, p, [3, 8, 0])  # a wrong read: the executor follows it, not the truth
    np.testing.assert_allclose(view["state"]["obj_to_goal_pos"], p["state"]["initial_poses"]["3"][:3] + touch - tcp)
    p = _colours_privileged(true=(5, 1, 7), touched=(3,))
    view = _view(SEQ, p, [3, 8, 0])
    np.testing.assert_allclose(view["state"]["obj_to_goal_pos"], p["state"]["initial_poses"]["8"][:3] + touch - tcp)
    # a bunch has no order: the lowest read colour first, as the env's own guidance
    view = _view(BUNCH, _colours_privileged(), [8, 3, 5])
    np.testing.assert_allclose(view["state"]["obj_to_goal_pos"], p["state"]["initial_poses"]["3"][:3] + touch - tcp)


def test_colour_executor_presses_the_button_once_every_read_colour_is_touched():
    p = _colours_privileged(true=(5, 1, 7), touched=(5, 1, 7))
    view = _view(SEQ, p, [5, 1, 7])
    assert bool(view["state"]["button_pressable"])
    np.testing.assert_allclose(view["state"]["obj_to_goal_pos"], np.array([-0.1, 0.3, 0.063]) - p["tcp_pose"][:3])


def test_colour_executor_holds_still_before_the_answer_phase_and_sees_no_answer_key():
    view = _view(SEQ, _colours_privileged(step=100, cue=60, empty=100), [5, 1, 7])
    assert not np.any(view["state"]["obj_to_goal_pos"]) and not bool(view["state"]["button_pressable"])
    view = _view(SEQ, _colours_privileged(), [3, 8, 0])
    assert int(view["oracle_info"][0]) == 3  # the read, never the truth
    state = view["state"]
    for key in ANSWER_KEYS["colors"]:
        if key.startswith("state."):
            name = key.split(".", 1)[1]
            assert name not in state or name in ("obj_to_goal_pos", "button_pressable")  # rewritten from the read
    assert "next_target_mask" not in state and "task_cue" not in view


def test_touch_executor_does_not_touch_the_cue_while_it_is_shown():
    """The env scores a touch of the cue cube during the cue; the executor waits for the answer phase."""
    from memarena.policies.actors.reference import executor_view

    p = _colours_privileged(step=10, cue=60, empty=100)
    p["state"]["masks"] = {str(k): np.asarray([k == 2]) for k in range(3)}
    view = executor_view(p, np.asarray(2), latent_for(RC))
    assert "obj_to_goal_pos" not in view["state"] and not view["state"]["masks"]


def test_the_recording_oracle_holds_still_until_the_answer_phase():
    """Recordings must not carry the answer in the arm's pose: before the answer phase the oracle
    (and so every ``oracle``/``noisy`` recording) does not move towards the target's announced position."""
    from memarena.policies.actors.oracle_mikasa import MikasaOracle

    from memarena.episode import ActionSpec

    oracle = MikasaOracle(SUITES.get("mikasa-long"))
    oracle.reset(EpisodeKey("mikasa-long", RC, 0, 0), "", ActionSpec(dim=7, low=-1.0, high=1.0, control_mode="pd_ee_delta_pose"))
    p = _colours_privileged(step=70, cue=60, empty=100)
    p["state"]["masks"] = {str(k): np.asarray([k == 2]) for k in range(3)}
    p["oracle_info"] = np.asarray(2)
    for step in (0, 30, 159):  # the cue, then the empty delay
        p["elapsed_steps"] = step
        assert not np.any(oracle.act(None, _frame(p))[0, :3])
    p["elapsed_steps"] = 160  # the answer phase: over the target
    assert np.linalg.norm(oracle.act(None, _frame(p))[0, :3]) > 0.1


def _frame(privileged: dict):
    from memarena.episode import Frame

    return Frame(step=int(privileged["elapsed_steps"]), t=0.0, history_image=None, current_images={}, proprio=np.zeros(1),
                 privileged=privileged)


# ---- the real simulator ------------------------------------------------------------------------------


@pytest.mark.parametrize("task", [RC, SEQ, BUNCH])
@needs_mikasa
def test_every_cue_of_the_cards_seeds_is_sampled_at_two_fps(task):
    """Each cue (a colour of a sequence, the bunch, the RememberColor cube) lasts >= stride steps, so the
    fixed f_v clock samples it at least once: checked on the env's own draw for every protocol seed."""
    from memarena.adapters.mikasa import MikasaAdapter

    spec = SUITES.get("mikasa-long")
    stride, n = spec.memory.stride, spec.card.task(task).episodes
    adapter = MikasaAdapter(spec)
    adapter.make(task)
    try:
        shortest = []
        for i in range(n):
            adapter.reset(EpisodeKey(spec.name, task, i, spec.card.seed_base + i))
            env = adapter.env.unwrapped
            per_cue = getattr(env, "cue_step_duration_per_env", env.cue_steps_per_env)
            shortest.append(int(np.asarray(per_cue.cpu()).min()))
    finally:
        adapter.close()
    assert min(shortest) >= stride, f"{task}: a cue of {min(shortest)} steps can fall between samples"


@needs_mikasa
def test_the_executor_ceiling_solves_each_long_family(tmp_path):
    """With the true latent the executor solves RememberColor3-Long, SeqOfColors3-Long and
    BunchOfColors3-Long (seed 0): the long tasks are within reach of the executor the readers drive."""
    from memarena.run.runner import RunConfig, run

    summary = run(RunConfig(suite="mikasa-long", policy="symbolic-gt", actor="reference", actor_options={"latent": "true"},
                            tasks=(RC, SEQ, BUNCH), episodes=1, workers=1, output=tmp_path, run_name="ceiling"))
    assert summary.counted == 3 and summary.successes == 3
    # each row records the executor's answers: read at every answer-phase decision, never changed
    from memarena.run.results import load_runs

    for info in load_runs([summary.run_dir]).rows["info"]:
        acted = json.loads(info)["actor"]
        assert acted["answer_reads"] > 0 and acted["answer_changes"] == 0


@pytest.fixture(scope="module")
def long_recordings(tmp_path_factory):
    """Two RememberColor3-Long training episodes recorded from the real simulator (seeds 10000, 10001)."""
    from memarena.reference.collect import collect

    return collect("mikasa-long", [RC], 2, tmp_path_factory.mktemp("rec"), log=lambda *_: None)


@needs_mikasa
def test_a_long_recording_keeps_the_sampled_and_decision_steps_only(long_recordings):
    from memarena.reference.collect import load_episode

    for path in long_recordings:
        ep = load_episode(path)
        steps = ep["steps"].tolist()
        expected = [t for t in range(ep["meta"]["steps"] + 1) if t % 10 == 0 or t % 8 == 0]
        assert steps == expected
        assert all(h.any() for h in ep["history"])  # every kept frame was rendered, none is a placeholder
        privileged = json.loads(str(ep["privileged"][0]))
        cue, empty = privileged["state"]["cue_steps_per_env"], privileged["state"]["empty_steps_per_env"]
        assert ep["meta"]["steps"] > cue + empty  # the oracle did not end it by touching the cue while it was shown


@needs_mikasa
def test_collect_compact_records_the_compact_copy_of_the_full_recording(long_recordings, tmp_path):
    from memarena.reference.collect import collect, compact_arrays, load_episode

    (path,) = collect("mikasa-long", [RC], 1, tmp_path, log=lambda *_: None, compact=True)
    got, full = load_episode(path), load_episode(long_recordings[0])
    want = compact_arrays(full)
    assert path.name == long_recordings[0].name and got["meta"] == full["meta"] | {"compact": 64}
    assert got.keys() == want.keys() and all(np.array_equal(got[k], want[k]) for k in want if k != "meta")
    assert got["history"].shape[1:] == (64, 64, 3) and len(got["history"]) == len(full["history"])


@needs_mikasa
@pytest.mark.parametrize("memory", ["native", "retrieval", "compression", "recurrent", "symbolic-gt", "current"])
def test_a_reader_trained_on_compact_copies_of_recordings_is_the_reader_trained_on_the_recordings(
        long_recordings, tmp_path, memory):
    """The shipped training set holds compact copies (history at the reader's 64x64 input, no current
    camera: ~2% of the size); every interface trains on them to the same weights, bit for bit."""
    torch = pytest.importorskip("torch")
    from memarena.reference.collect import compact
    from memarena.reference.train import TrainConfig, load, train

    small = [compact(f, tmp_path / "compact" / f.name) for f in long_recordings]
    assert sum(f.stat().st_size for f in small) < 0.1 * sum(f.stat().st_size for f in long_recordings)
    cfg = TrainConfig(steps=3, episodes_per_step=2, decisions_per_episode=2)
    for name, files in (("full", list(long_recordings)), ("compact", small)):
        train(memory, files, tmp_path / f"{name}.pt", suite="mikasa-long", config=cfg, log=lambda *_: None)
    full, short = load(tmp_path / "full.pt"), load(tmp_path / "compact.pt")
    assert (full.module_state is None) == (short.module_state is None)  # a compressor or a cell, or neither
    for a, b in ((full.reader.state_dict(), short.reader.state_dict()), (full.module_state or {}, short.module_state or {})):
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_the_shipped_training_set_holds_the_compact_recordings_of_every_card_task_under_the_documented_hash():
    """30 episodes of each of the seven tasks (seeds 10000+, never a probe's or the protocol's), each a
    compact copy of a sparse recording: the sampled and decision steps, at the reader's input size."""
    from pathlib import Path

    from memarena.checkpoints import checkpoint_dir
    from memarena.reference.collect import TRAIN_SEED_START, episode_files, load_episode, recorded
    from memarena.reference.train import data_hash

    spec = SUITES.get("mikasa-long")
    files = episode_files(checkpoint_dir() / "train" / "mikasa-long")
    assert sorted(f.name for f in files) == sorted(f"{t.name}__{i:05d}__{TRAIN_SEED_START + i}.npz"
                                                   for t in spec.card.tasks for i in range(30))
    for f in files:
        ep = load_episode(f)
        meta = ep["meta"]
        assert f.name.startswith(meta["task"] + "__") and meta["seed"] == TRAIN_SEED_START + meta["episode_index"]
        assert meta["compact"] == 64 and ep["history"].shape[1:] == (64, 64, 3)
        assert ep["steps"].tolist() == [t for t in range(meta["steps"] + 1) if recorded(t, spec.memory)]
        assert len(ep["latent"]) == len(ep["privileged"]) == len(ep["history"])
    doc = (Path(__file__).resolve().parents[1] / "docs" / "reference.md").read_text()
    assert f"`{data_hash(files)}`" in doc  # the documented data hash is this set's


def test_training_names_the_answers_its_recordings_never_hold_and_the_shipped_long_set_misses_colour_6():
    """A class no training episode holds cannot be learned by any interface's reader: RememberColor9-Long's
    30 shipped episodes never show colour 6, which three of the protocol's 20 episodes draw (the
    comparison's failures of every reader there), and ``train`` says so before it trains."""
    from memarena.checkpoints import checkpoint_dir
    from memarena.reference.collect import episode_files, load_episode
    from memarena.reference.train import label_gaps

    assert label_gaps({"RememberColor3-Long-VLA-v0": [np.asarray(0), np.asarray(2)]}) == {"RememberColor3-Long-VLA-v0": [1]}
    assert label_gaps({SEQ: [np.asarray([0, 1, 2]), np.asarray([3, 4, 5]), np.asarray([6, 7, 8])]}) == {}
    assert label_gaps({"InterceptMedium-VLA-v0": [np.asarray([0.1, 0.6])]}) == {}  # continuous: no classes
    seen: dict = {}
    for f in episode_files(checkpoint_dir() / "train" / "mikasa-long"):
        ep = load_episode(f)
        seen.setdefault(ep["meta"]["task"], []).append(np.asarray(ep["latent"][-1]))
    assert label_gaps(seen) == {"RememberColor9-Long-VLA-v0": [6]}


def test_cover_takes_later_seeds_in_order_until_every_answer_is_shown_often_enough():
    from memarena.reference.collect import cover_seeds

    colours = {0: 0, 1: 0, 2: 1, 3: 0, 4: 2, 5: 1, 6: 2, 7: 1}
    assert cover_seeds(colours.get, 0, 2, 3, 1) == [2, 4]  # the block shows 0 twice; 2 and 4 bring 1 and 2
    assert cover_seeds(colours.get, 0, 2, 3, 2) == [2, 4, 5, 6]  # 3 (a third 0) is passed over
    assert cover_seeds(colours.get, 0, 8, 3, 2) == []  # the block already shows each answer twice
    sets = {0: [0, 1], 1: [0, 1], 2: [1, 2], 3: [0, 2]}
    assert cover_seeds(sets.get, 0, 2, 3, 2) == [2, 3]  # a set counts once for each colour it holds
    said: list[str] = []
    assert cover_seeds(lambda seed: 0, 0, 1, 2, 1, scan=5, log=said.append) == []
    assert said == ["warning: answers [1] are shown by fewer than 1 episode after 6 seeds"]


@needs_mikasa
def test_collect_cover_records_the_seeds_that_show_an_answer_the_training_set_misses(tmp_path):
    """The shipped RememberColor9-Long training set (seeds 10000-10029) never shows colour 6. The
    answer read at reset is the recorded one, so ``--cover`` finds the seeds that show it without
    recording the others, records them beside the block, and a second call records nothing."""
    import shutil

    from memarena.checkpoints import checkpoint_dir
    from memarena.reference.collect import answer_at_reset, collect, cover_seeds, episode_files, load_episode
    from memarena.reference.train import label_gaps

    task = "RememberColor9-Long-VLA-v0"
    shipped = episode_files(checkpoint_dir() / "train" / "mikasa-long", [task])
    spec = SUITES.get("mikasa-long")
    adapter = load_object(spec.adapter)(spec, **spec.adapter_options)
    try:
        adapter.make(task)
        for f in shipped:
            ep = load_episode(f)
            got = answer_at_reset(adapter, "mikasa-long", task, ep["meta"]["episode_index"], ep["meta"]["seed"])
            assert int(got) == int(ep["latent"][0])
        answer = lambda seed: answer_at_reset(adapter, "mikasa-long", task, seed - 10_000, seed)  # noqa: E731
        assert cover_seeds(answer, 10_000, 30, 9, 3) == [10030, 10035, 10045, 10046, 10067]
    finally:
        adapter.close()
    for f in shipped:
        shutil.copy(f, tmp_path / f.name)
    said: list[str] = []
    files = collect("mikasa-long", [task], 30, tmp_path, compact=True, cover=1, log=said.append)
    assert len(files) == 31 and files[-1].name == f"{task}__00030__10030.npz"
    added = load_episode(files[-1])
    assert (added["latent"] == 6).all() and added["meta"]["seed"] == 10030
    # the stored covered set's episode of that seed (results/answer-cover/extra/) is this recording
    stored = load_episode(Path(__file__).resolve().parents[1] / "results/answer-cover/extra/train" / files[-1].name)
    assert stored["meta"] == added["meta"] and all(np.array_equal(stored[k], added[k]) for k in added if k != "meta")
    assert label_gaps({task: [load_episode(f)["latent"][0] for f in files]}) == {}
    assert f"{task}: 1 more seed, so that every answer is shown by at least 1 episode (10030)" in said
    said.clear()
    assert collect("mikasa-long", [task], 30, tmp_path, compact=True, cover=1, log=said.append) == files
    assert not [m for m in said if "steps, success=" in m]  # nothing recorded again


def test_train_warns_of_an_answer_its_recordings_never_hold(tmp_path):
    pytest.importorskip("torch")
    from memarena.checkpoints import checkpoint_dir
    from memarena.reference.collect import episode_files
    from memarena.reference.train import TrainConfig, train

    two = episode_files(checkpoint_dir() / "train" / "mikasa-long", ["RememberColor3-Long-VLA-v0"])[:2]
    said: list[str] = []
    train("current", two, tmp_path / "r.pt", suite="mikasa-long", config=TrainConfig(steps=1, mask_variants=0),
          log=said.append)
    warned = [m for m in said if "warning" in m]
    assert len(warned) == 1 and "RememberColor3-Long-VLA-v0: cue_colour" in warned[0] and "never appears" in warned[0]


def test_sequence_and_set_heads_train_on_their_own_losses():
    """A sequence head is scored position by position (cross-entropy over 9 colours each), a set head
    colour by colour (in the set or not): uniform outputs cost exactly L·ln 9 and 9·ln 2."""
    torch = pytest.importorskip("torch")
    from memarena.reference.train import Episode, _loss

    for task, expected in ((SEQ, 3 * math.log(9)), (BUNCH, 9 * math.log(2))):
        spec = latent_for(task)
        ep = Episode(task, spec, np.tile(np.asarray([7, 2, 4]), (5, 1)), items=[], length=5)
        out = torch.zeros(2, spec.head_size, requires_grad=True)
        loss = _loss({spec.head: out}, [(ep, 1), (ep, 3)])
        assert float(loss) == pytest.approx(expected, rel=1e-6)
        loss.backward()
        # the gradient pushes up exactly the true colours (per position for a sequence)
        grad = -out.grad[0].reshape(-1, 9) if spec.kind == "sequence" else -out.grad[0][None]
        assert set(np.flatnonzero(grad.numpy().max(axis=0) > 0)) == {2, 4, 7}


def test_a_suite_without_shipped_readers_is_refused_at_planning(tmp_path):
    """No reader is shipped for RoboMME: the run stops before any episode, naming what to do."""
    from memarena.errors import UsageError
    from memarena.run.prepare import prepare
    from memarena.run.runner import RunConfig

    with pytest.raises(UsageError, match="no reader is shipped for suite 'robomme'.*checkpoint=PATH"):
        prepare(RunConfig(suite="robomme", policy="native", actor="reference", output=tmp_path))
    assert not any(tmp_path.iterdir())


def test_the_ceiling_needs_no_reader(tmp_path):
    from memarena.run.prepare import prepare
    from memarena.run.runner import RunConfig

    ceiling = prepare(RunConfig(suite="mikasa-long", policy="current", actor="reference",
                                actor_options={"latent": "true"}, output=tmp_path))
    assert ceiling.config.actor_options["latent"] == "true"


@needs_mikasa
def test_a_run_of_a_task_its_reader_was_not_trained_on_is_told_so_and_records_each_episode_with_the_reason(tmp_path):
    """The shipped mikasa-long readers cover every card task. A reader trained on fewer (here the shipped
    native reader with RememberColor3-Long alone in its record): `memarena run` says so before it starts,
    and an episode of another task is recorded as an error with the reason on the real simulator,
    without stepping it."""
    import subprocess
    import sys

    import torch

    from memarena.checkpoints import read_checkpoint, shipped_checkpoint
    from memarena.run.results import load_runs

    raw, _ = read_checkpoint(shipped_checkpoint("mikasa-long", "native"))
    assert sorted(raw["tasks"]) == sorted(t.name for t in SUITES.get("mikasa-long").card.tasks)
    narrow = tmp_path / "rc3-native.pt"
    torch.save({**raw, "tasks": [RC]}, narrow)
    result = subprocess.run([sys.executable, "-m", "memarena", "run", "--suite", "mikasa-long", "--policy", "native",
                             "--actor-option", f"checkpoint={narrow}", "--tasks", "RememberColor5-Long-VLA-v0",
                             "--episodes", "2", "--workers", "1", "--output", str(tmp_path / "runs")],
                            capture_output=True, text=True, timeout=600, env=os.environ | {"COLUMNS": "200"})
    assert result.returncode == 1, result.stdout + result.stderr  # not one episode ran
    said = " ".join((result.stdout + result.stderr).split())
    assert f"rc3-native.pt covers {RC}; the 2 episodes of RememberColor5-Long-VLA-v0 will not run" in said
    assert f"--tasks {RC} runs only those" in said
    rows = load_runs([tmp_path / "runs"]).rows
    assert len(rows) == 2 and (rows["status"] == "error").all() and (rows["steps"] == 0).all()
    assert rows["failure_reason"].str.startswith(
        "TaskNotCovered: reference actor: checkpoint rc3-native.pt has no reader for 'RememberColor5-Long-VLA-v0'").all()
