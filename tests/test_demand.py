"""Demand-driven rendering: what each consumer declares, the requests the loop makes from it, and
exactness on the real simulators (MIKASA-Robo, LIBERO): the same rows, and the same bytes in every
frame a memory keeps and every input an actor reads, as with ``--render all``."""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import json

import numpy as np
import pytest
from memarena.policies.actors.basic import ZeroActor
from memarena.policies.current import CurrentFrameMemory
from memarena.policies.native import NativeMemory
from memarena.policies.symbolic import GroundTruthSymbolicMemory
from sims import HAVE_MIKASA, MIKASA_MISSING

from memarena.cards import mikasa, robomme
from memarena.demand import HISTORY, RENDER_ALL, RENDER_NONE, Demand, RenderRequest, cameras, placeholder
from memarena.episode import ActionSpec, EpisodeKey, Frame, StepResult
from memarena.run.loop import run_episode
from memarena.window import is_decision

CFG = robomme.MEMORY  # s = 10, n_e = 15 (RoboMME)
HAVE_LIBERO = importlib.util.find_spec("libero") is not None and importlib.util.find_spec("robosuite") is not None


def reset(memory, config=CFG):
    memory.reset("task", config)
    return memory


# -- what consumers declare -----------------------------------------------------------------------
def test_native_memory_keeps_the_stream_samples_and_the_decision_frame():
    mem = reset(NativeMemory())
    assert [j for j in range(35) if mem.history_demand(j, False)] == [0, 10, 20, 30]
    assert mem.history_demand(7, True)


def test_current_memory_reads_only_the_decision_frame_and_symbolic_gt_no_pixels():
    cur, gt = reset(CurrentFrameMemory()), reset(GroundTruthSymbolicMemory())
    assert not cur.history_demand(10, False) and cur.history_demand(11, True)
    assert not gt.history_demand(0, True) and not gt.history_demand(10, False)


def test_floors_and_the_oracle_read_no_camera():
    from memarena.policies.actors.oracle_mikasa import MikasaOracle

    for actor in (ZeroActor(mikasa.SUITE), MikasaOracle(mikasa.SUITE)):
        assert actor.render_demand(True) == RENDER_NONE and actor.render_demand(False) == RENDER_NONE


def test_openpi_actor_reads_what_its_observation_map_sends_at_decisions_only():
    pytest.importorskip("openpi_client")
    from types import SimpleNamespace

    from memarena.policies.actors.openpi import OpenPIActor, default_obs_map

    def demand(obs_map, decision):  # no server needed to ask what an observation map sends
        return OpenPIActor.render_demand(SimpleNamespace(obs_map=obs_map, suite=mikasa.SUITE), decision)

    wrist_only = {"observation/wrist_image": "current.wrist", "observation/state": "proprio"}
    assert demand(wrist_only, True) == cameras("wrist") and demand(wrist_only, False) == RENDER_NONE
    assert demand(default_obs_map(mikasa.SUITE), True) == RenderRequest(True, frozenset({"wrist"}))


def test_a_consumer_that_declares_nothing_is_handed_everything():
    class Silent:
        def reset(self, *a): ...

    demand = Demand(Silent(), Silent())
    assert demand.request(3, False) == RenderRequest(True, frozenset())  # memory: every history frame
    assert demand.request(3, True) == RENDER_ALL  # actor: everything at its decisions


def test_render_all_and_recorded_episodes_request_everything():
    mem, actor = reset(GroundTruthSymbolicMemory()), ZeroActor(mikasa.SUITE)
    assert Demand(mem, actor).request(5, True) == RENDER_NONE
    assert Demand(mem, actor, mode="all").request(5, False) == RENDER_ALL
    assert Demand(mem, actor, recording=True).request(5, False) == RENDER_ALL
    with pytest.raises(ValueError):
        Demand(mem, actor, mode="some")


def test_requests_combine_and_name_what_they_render():
    req = RenderRequest(True, frozenset()) | cameras("wrist")
    assert req == RenderRequest(True, frozenset({"wrist"})) and req.names(("wrist", "left")) == {HISTORY, "wrist"}
    assert (req | RENDER_ALL).everything and RENDER_NONE.nothing
    p = placeholder((4, 5, 3))
    assert p.shape == (4, 5, 3) and not p.flags.writeable and p.max() == 0


# -- the loop: decisions on the card's schedule, requests that know which frames decisions read -------
class RecordingAdapter:
    """A unit-test double for the loop's logic: records each step's request."""

    renders_on_demand = True
    action_spec = ActionSpec(dim=2, control_mode="test")

    def __init__(self):
        self.requests: list[tuple[int, RenderRequest]] = []
        self.step_no = 0

    def reset(self, key, render=RENDER_ALL):
        self.step_no = 0
        self.requests.append((0, render))
        return [Frame(0, 0.0, np.zeros((1, 1, 3), np.uint8))], "go"

    def step(self, action, render=RENDER_ALL):
        self.step_no += 1
        self.requests.append((self.step_no, render))
        return StepResult([Frame(self.step_no, self.step_no / 20, np.zeros((1, 1, 3), np.uint8))])


def loop(follow: bool, chunk: int, max_steps: int = 40, n_e: int = 8):
    adapter, decided = RecordingAdapter(), []
    mem = reset(CurrentFrameMemory())
    demand = Demand(mem, ZeroActor(mikasa.SUITE))

    def decide(frame):
        decided.append(frame.step)
        return np.zeros((chunk, 2), np.float32)

    run_episode(adapter, EpisodeKey("s", "t", 0, 0), max_steps=max_steps, success_rule="once", execute_steps=n_e,
                start=lambda f, i: None, decide=decide, observe=lambda f: None,
                follow=(lambda f: np.zeros(2, np.float32)) if follow else None, request=demand.request)
    return decided, adapter.requests


def test_a_closed_loop_actor_decides_every_n_e_steps_and_follows_in_between():
    decided, requests = loop(follow=True, chunk=1)
    assert decided == [0, 8, 16, 24, 32]
    # the one rule replays, recordings and mechanism measures use for where a run decides
    assert decided == [s for s in range(40) if is_decision(s, 8)] == np.flatnonzero(is_decision(np.arange(40), 8)).tolist()
    assert [s for s, r in requests if r.history] == decided  # the current memory reads only decision frames
    assert len(requests) == 41


def test_a_short_chunk_without_follow_is_asked_sooner_and_its_frames_are_requested():
    decided, requests = loop(follow=False, chunk=3)
    assert decided == list(range(0, 40, 3))
    assert [s for s, r in requests if r.history] == decided


def test_no_decision_is_requested_on_the_last_step():
    decided, requests = loop(follow=True, chunk=1, max_steps=16)
    assert decided == [0, 8] and not requests[-1][1].history


# -- exactness on the real simulators ---------------------------------------------------------------
def _digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a))
        h.update(str(a.shape).encode() + str(a.dtype).encode() + a.tobytes())
    return h.hexdigest()[:16]


def _plain(value):
    from memarena.reference.collect import plain_privileged

    return json.dumps(plain_privileged(value), sort_keys=True, default=str)


SEEN: list[tuple] = []  # (consumer, event, step, digest), in order


@pytest.fixture
def registries():
    """The suites, memories and actors a test registers are gone after it (other tests list them all)."""
    from memarena.registry import ACTORS, MEMORY, SUITES

    saved = [(r, dict(r._entries), dict(r._origin), dict(r._resolved)) for r in (SUITES, MEMORY, ACTORS)]
    yield
    for r, entries, origin, resolved in saved:
        r._entries, r._origin, r._resolved = entries, origin, resolved


class SpyNative(NativeMemory):
    """Native memory that logs the bytes of every frame it keeps and every context it returns."""

    name = "spy-native"

    def write(self, frame):
        if frame.step % self.cfg.stride == 0:
            SEEN.append(("memory", "keep", frame.step, _digest(frame.history_image)))
        super().write(frame)

    def read(self, now):
        ctx = super().read(now)
        SEEN.append(("memory", "read", now.step, _digest(ctx.frames, ctx.steps, ctx.timestamps_s)))
        return ctx


def _actor_reads(actor, context, frame, decision: bool) -> tuple:
    demand = actor.render_demand(decision)
    images = [v for k, v in sorted(frame.current_images.items()) if demand.wants(k) and demand.cameras]
    history = [frame.history_image] if demand.history else []
    arrays = [getattr(context, f) for f in ("frames", "steps", "timestamps_s") if context is not None]
    return _digest(*arrays, *images, *history, frame.proprio), _plain(frame.privileged)


def spy_actor(base):
    class Spy(base):
        def act(self, context, frame):
            SEEN.append(("actor", "act", frame.step, _actor_reads(self, context, frame, True)))
            return super().act(context, frame)

        def follow(self, frame):
            SEEN.append(("actor", "follow", frame.step, _actor_reads(self, None, frame, False)))
            return super().follow(frame)

    return Spy


def _run_both(tmp_path, suite, policy, actor, tasks, episodes, **extra):
    from memarena.run.config import RunConfig
    from memarena.run.results import load_rows
    from memarena.run.runner import run

    out = {}
    for mode in ("demand", "all"):
        SEEN.clear()
        cfg = RunConfig(suite=suite, policy=policy, actor=actor, tasks=tasks, episodes=episodes, workers=1,
                        render=mode, output=tmp_path, run_name=mode, **extra)
        run(cfg)
        rows = load_rows(tmp_path / mode).sort_values("episode_id").reset_index(drop=True)
        out[mode] = (rows, list(SEEN))
    return out


ROW_COLUMNS = ["episode_id", "status", "success", "steps", "termination_reason", "stages_done", "decisions",
               "tokens_per_decision_mean", "tokens_per_decision_max", "memory_bytes_peak", "memory_config_hash",
               "protocol_hash", "checkpoint_sha256"]


def _assert_same(out):
    (rows_d, seen_d), (rows_a, seen_a) = out["demand"], out["all"]
    assert (rows_d["status"] == "ok").all(), rows_d[["episode_id", "failure_reason"]]
    assert rows_d[ROW_COLUMNS].equals(rows_a[ROW_COLUMNS])
    assert len(seen_d) > 0 and seen_d == seen_a


@pytest.mark.mikasa
@pytest.mark.sim
@pytest.mark.skipif(not HAVE_MIKASA, reason=MIKASA_MISSING)
def test_mikasa_demand_rendering_changes_nothing_any_consumer_sees(tmp_path, registries):
    from memarena.policies.actors.reference import ReferenceActor

    from memarena.registry import register_actor, register_memory

    register_memory("spy-native", SpyNative)
    register_actor("spy-reference", spy_actor(ReferenceActor))
    out = _run_both(tmp_path, "mikasa", "spy-native", "spy-reference",
                    ("RememberColor3-VLA-v0", "InterceptMedium-VLA-v0"), 2, actor_options={"memory": "native"})
    _assert_same(out)
    rows, seen = out["demand"]
    assert set(rows["task"]) == {"RememberColor3-VLA-v0", "InterceptMedium-VLA-v0"}
    follows = [s for c, e, s, _ in seen if e == "follow"]
    assert follows and all(d % 8 for d in follows)  # the executor acts between decisions, every 8 steps


class ChunkedWristActor(ZeroActor):
    """Reads the wrist camera at decisions and returns a seeded chunk of H actions (a VLA's pattern)."""

    name = "chunked-wrist"

    def reset(self, key, instruction, action_spec):
        super().reset(key, instruction, action_spec)
        self._rng = key.rng("test.chunked")

    def render_demand(self, decision):
        return cameras("wrist") if decision else RENDER_NONE

    def act(self, context, frame):
        SEEN.append(("actor", "act", frame.step, _digest(frame.current_images["wrist"], context.frames)))
        chunk = self._rng.uniform(-0.3, 0.3, (self.suite.memory.horizon, self.action_spec.dim)).astype(np.float32)
        chunk[:, -1] = -1.0
        return chunk

    follow = None  # open loop within a chunk


@pytest.mark.libero
@pytest.mark.sim
@pytest.mark.skipif(not HAVE_LIBERO, reason="LIBERO not installed (bash scripts/install/libero.sh)")
def test_libero_demand_rendering_changes_nothing_any_consumer_sees(tmp_path, registries):
    from memarena.cards import libero
    from memarena.registry import register_actor, register_memory, register_suite

    task = dataclasses.replace(libero.CARD.tasks[0], max_steps=40)
    card = dataclasses.replace(libero.CARD, name="libero-short", tasks=(task,))
    register_suite("libero-short", dataclasses.replace(libero.SUITE, card=card, report=None))
    register_memory("spy-native", SpyNative)
    register_actor("chunked-wrist", ChunkedWristActor)
    out = _run_both(tmp_path, "libero-short", "spy-native", "chunked-wrist", (task.name,), 1)
    _assert_same(out)
    rows, seen = out["demand"]
    assert rows["steps"].tolist() == [40]
    assert [s for c, e, s, _ in seen if e == "act"] == list(range(0, 40, libero.MEMORY.execute_steps))
