"""RoboMME: the card, the observation translation, and (where RoboMME is installed) the real simulator."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from memarena.adapters import robomme as adapter

from memarena.cards.robomme import CARD, CATEGORIES, STICK_TASKS, SUITE
from memarena.errors import NotInstalled

HAS_ROBOMME = importlib.util.find_spec("robomme") is not None
needs_robomme = pytest.mark.skipif(not HAS_ROBOMME, reason="RoboMME is not installed (see docs/suites-external.md)")


def test_card_is_the_official_test_protocol():
    assert len(CARD.tasks) == 16 and CARD.categories == tuple(CATEGORIES)
    assert all(len(names) == 4 for names in CATEGORIES.values())
    assert {t.max_steps for t in CARD.tasks} == {1300} and {t.episodes for t in CARD.tasks} == {50}
    assert CARD.total_episodes == 800 and CARD.control_hz == 20.0
    assert all(len(t.attrs["split_sha256"]) == 16 and t.attrs["split"] == "test" for t in CARD.tasks)
    assert [t.name for t in CARD.tasks if t.attrs["stick"]] == list(STICK_TASKS)
    assert CARD.key("PickXtimes", 3).seed == 3  # the split index; the split's own seed is in info
    assert SUITE.memory.action_dim == adapter.ACTION_SPEC.dim == 8


def test_split_digest_is_order_independent():
    rows = [{"episode": 1, "seed": 510100, "difficulty": "easy"}, {"episode": 0, "seed": 510000, "difficulty": "hard"}]
    assert adapter.split_digest(rows) == adapter.split_digest(rows[::-1])
    assert adapter.split_digest(rows) != adapter.split_digest(rows[:1])


def _obs(n: int) -> dict:
    return {
        "front_rgb_list": [np.full((256, 256, 3), i, np.uint8) for i in range(n)],
        "wrist_rgb_list": [np.zeros((128, 128, 3), np.uint8) for _ in range(n)],
        "joint_state_list": [np.arange(7, dtype=np.float32) for _ in range(n)],
        "gripper_state_list": [np.ones(2, np.float32) for _ in range(n)],
        "eef_state_list": [np.full(6, 0.5) for _ in range(n)],
    }


def test_every_listed_frame_becomes_a_frame_with_consecutive_steps():
    frames = adapter.frames_from_obs(_obs(5), first_step=0, hz=20.0, extra={"robomme_seed": 7}, conditioning=4)
    assert [f.step for f in frames] == [0, 1, 2, 3, 4]
    assert [f.t for f in frames] == pytest.approx([0, 0.05, 0.1, 0.15, 0.2])
    assert [f.privileged["conditioning"] for f in frames] == [True] * 4 + [False]
    assert int(frames[2].history_image[0, 0, 0]) == 2
    assert frames[0].proprio.shape == (len(adapter.PROPRIO_LAYOUT),) == (15,)
    assert frames[0].current_images["wrist"].shape == (128, 128, 3)
    later = adapter.frames_from_obs(_obs(1), first_step=5, hz=20.0, extra={})
    assert later[0].step == 5 and not later[0].privileged["conditioning"]
    assert frames[0].public().privileged == {}


def test_constructing_the_adapter_starts_no_simulator():
    code = textwrap.dedent("""
        import sys
        from memarena.cards.robomme import SUITE
        from memarena.adapters.robomme import RoboMMEAdapter
        RoboMMEAdapter(SUITE)
        heavy = [m for m in ("robomme", "mani_skill", "sapien", "torch") if m in sys.modules]
        assert not heavy, heavy
    """)
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_make_without_robomme_raises_not_installed_with_the_fix(monkeypatch):
    monkeypatch.setitem(sys.modules, "robomme", None)
    monkeypatch.setitem(sys.modules, "robomme.env_record_wrapper", None)
    with pytest.raises(NotInstalled, match="pip install --no-deps -e"):
        adapter.RoboMMEAdapter(SUITE).make("PickXtimes")
    with pytest.raises(NotInstalled, match="RoboMME is not importable"):
        adapter.preflight(SUITE)


def test_unknown_options_are_refused():
    from memarena.errors import UsageError

    with pytest.raises(UsageError, match="takes none"):
        adapter.RoboMMEAdapter(SUITE, split="val")


@needs_robomme
def test_installed_split_matches_the_card():
    for task in CARD.tasks:
        records = json.loads(adapter._metadata_file(task.name).read_text())["records"]
        assert len(records) == task.episodes
        assert adapter.split_digest(records) == task.attrs["split_sha256"], task.name


@needs_robomme
def test_stick_tasks_name_the_fork_on_stock_maniskill():
    if not adapter.fork_problems():
        pytest.skip("the installed mani-skill has RoboMME's fork changes")
    with pytest.raises(NotInstalled, match="YinpeiDai/ManiSkill"):
        adapter.RoboMMEAdapter(SUITE).make("RouteStick")


@pytest.mark.sim
@needs_robomme
def test_real_episode_start_and_steps():
    """PickXtimes episode 0 (no conditioning video): reset, three steps (~15 s on a CPU)."""
    code = textwrap.dedent("""
        import numpy as np
        from memarena.cards.robomme import SUITE
        from memarena.adapters.robomme import RoboMMEAdapter
        a = RoboMMEAdapter(SUITE)
        frames, instruction = a.reset(SUITE.card.key("PickXtimes", 0))
        assert "pick up" in instruction and frames[-1].step == len(frames) - 1
        assert frames[-1].history_image.shape == (256, 256, 3) and frames[-1].proprio.shape == (15,)
        home = np.array([0, 0, 0, -np.pi / 2, 0, np.pi / 2, np.pi / 4, 1], np.float32)
        for i in range(3):
            r = a.step(home)
        assert r.frames[-1].step == len(frames) + 2 and r.info["status"] == "ongoing"
        assert r.info["robomme_seed"] == 510000 and not r.success
        a.close()
        print("ok")
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    if "Vulkan" in proc.stderr and proc.returncode:
        pytest.skip("no Vulkan device for SAPIEN (scripts/install/system.sh)")
    assert proc.returncode == 0 and "ok" in proc.stdout, proc.stderr[-3000:]


class _FakeEnv:
    def __init__(self, results):
        self.results = list(results)

    def step(self, action):
        return self.results.pop(0)


def test_step_numbers_frames_after_the_reset_and_maps_status():
    a = adapter.RoboMMEAdapter(SUITE)
    a._next_step, a._extra = 67, {"robomme_seed": 560000, "difficulty": "easy"}
    a.env = _FakeEnv([(_obs(1), 0.0, False, False, {"status": "ongoing"}),
                      (_obs(1), 0.0, True, False, {"status": "success"}),
                      (None, 0.0, True, False, {"status": "error", "error_message": "IK failed"})])
    first = a.step(np.zeros(8, np.float32))
    assert [f.step for f in first.frames] == [67] and not first.success and first.info["robomme_seed"] == 560000
    second = a.step(np.zeros(8, np.float32))
    assert second.success and second.terminated and second.frames[0].step == 68
    error = a.step(np.zeros(8, np.float32))  # FailAwareWrapper: no observation, a failed episode
    assert error.frames == [] and error.terminated and not error.success
    assert error.info["status"] == "error" and error.info["error_message"] == "IK failed"
