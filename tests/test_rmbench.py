"""RMBench: the card, the seed cache, the translation, and the errors on a machine without a GPU.

The simulator itself needs an NVIDIA GPU (cuRobo) and RMBench's own environment; nothing here starts it.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from memarena.adapters import rmbench as adapter

from memarena.cards.rmbench import CARD, ROOT_ENV, SUITE
from memarena.errors import NotInstalled, RenderingUnavailable, UsageError


def test_card_is_the_official_protocol():
    limits = {t.name: t.max_steps for t in CARD.tasks}
    assert limits == {"observe_and_pickup": 250, "rearrange_blocks": 700, "put_back_block": 500, "swap_blocks": 1000,
                      "swap_T": 600, "battery_try": 1000, "blocks_ranking_try": 3500, "cover_blocks": 1500,
                      "press_button": 1500, "place_block_mat": 1500}
    assert [t.category for t in CARD.tasks] == ["M(1)"] * 5 + ["M(n)"] * 5
    assert {t.episodes for t in CARD.tasks} == {100} and CARD.key("swap_T", 7).seed == 100007
    assert [t.name for t in CARD.tasks if not t.attrs["in_average"]] == ["place_block_mat"]
    assert {t.attrs["task_config"] for t in CARD.tasks} == {"demo_clean"}
    assert SUITE.memory.action_dim == adapter.ACTION_SPEC.dim == len(adapter.PROPRIO_LAYOUT) == 14


def test_seed_cache_round_trip_and_refusals(tmp_path):
    path = adapter.seed_cache_path("swap_T", tmp_path)
    assert path == tmp_path / "swap_T.json"
    data = adapter.read_seed_cache(path, "swap_T", "demo_clean")
    assert data["next_candidate"] == 100000 and data["solvable"] == []
    data["solvable"].append({"seed": 100002, "info": {"{A}": "red block"}})
    data["next_candidate"] = 100003
    adapter.write_seed_cache(path, data)
    assert adapter.read_seed_cache(path, "swap_T", "demo_clean") == data
    with pytest.raises(UsageError, match="another task"):
        adapter.read_seed_cache(path, "swap_blocks", "demo_clean")
    shorter = dict(data, solvable=[], next_candidate=100000)
    adapter.write_seed_cache(path, shorter)  # a concurrent writer with fewer seeds never shrinks the cache
    assert len(json.loads(path.read_text())["solvable"]) == 1
    path.write_text("{not json")
    with pytest.raises(UsageError, match="unreadable"):
        adapter.read_seed_cache(path, "swap_T", "demo_clean")


class _FakeExpert(adapter.RMBenchAdapter):
    """The seed search with a stand-in expert: every third candidate is solvable."""

    def __init__(self, cache_dir, **options):
        super().__init__(SUITE, seed_cache_dir=str(cache_dir), **options)
        self.task, self.tried = "swap_T", []
        self._cache_path = adapter.seed_cache_path("swap_T", cache_dir)
        self._cache = adapter.read_seed_cache(self._cache_path, "swap_T", "demo_clean")

    def _expert_solves(self, ep_num, seed):
        self.tried.append(seed)
        return {"n": ep_num} if seed % 3 == 0 else None


def test_seed_search_runs_the_expert_once_and_caches(tmp_path):
    first = _FakeExpert(tmp_path)
    assert first._solvable(2)["seed"] == 100008  # 100000 % 3 == 1 -> solvable 100002, 100005, 100008
    assert first._solvable(1) == {"seed": 100005, "info": {"n": 1}}
    assert first.tried == list(range(100000, 100009))  # each candidate tried once, in order
    second = _FakeExpert(tmp_path, search_seeds=False)
    assert [second._solvable(i)["seed"] for i in range(3)] == [100002, 100005, 100008]
    assert second.tried == []
    with pytest.raises(UsageError, match="search_seeds=true"):
        second._solvable(3)


def test_frames_follow_the_card_cameras():
    a = adapter.RMBenchAdapter(SUITE)
    a._step, a._seed = 3, 100002
    cam = {"rgb": np.zeros((240, 320, 3), np.uint8)}
    obs = {"observation": {"head_camera": cam, "left_camera": cam, "right_camera": cam},
           "joint_action": {"vector": np.arange(14, dtype=np.float64)}, "endpose": {"left_gripper": 1.0}}
    f = a._frame(obs)
    assert f.step == 3 and f.t == pytest.approx(3 * 15 / 250)
    assert set(f.current_images) == set(SUITE.memory.current_cameras) and f.history_image.shape == (240, 320, 3)
    assert f.proprio.dtype == np.float32 and f.proprio.shape == (14,)


def test_without_a_checkout_make_says_where_to_get_one(monkeypatch):
    monkeypatch.delenv(ROOT_ENV, raising=False)
    with pytest.raises(NotInstalled, match="RoboTwin-Platform/RMBench"):
        adapter.RMBenchAdapter(SUITE).make("swap_T")


def _fake_checkout(root):
    for rel in adapter.REQUIRED:
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text("")
    return root


@pytest.mark.skipif(adapter.cuda_device() is not None, reason="this machine has a CUDA device")
def test_on_a_cpu_machine_make_names_the_gpu_and_everything_else(tmp_path):
    root = _fake_checkout(tmp_path)
    with pytest.raises(RenderingUnavailable, match="NVIDIA GPU") as err:
        adapter.RMBenchAdapter(SUITE, root=str(root)).make("swap_T")
    assert "assets" in str(err.value) and "_install.sh" in str(err.value)
    with pytest.raises(RenderingUnavailable):
        adapter.preflight(SUITE, {"root": str(root)})
