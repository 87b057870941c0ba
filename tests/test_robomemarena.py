"""RoboMemArena: the card, the checkout resolution, and (with a checkout) the real simulator."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import textwrap
from collections import Counter
from pathlib import Path

import pytest
from memarena.adapters import robomemarena as adapter

from memarena.cards.robomemarena import CARD, ROOT_ENV, STAGES, SUITE
from memarena.errors import NotInstalled

ROOT = os.environ.get(ROOT_ENV, "")
HAS_CHECKOUT = bool(ROOT) and (Path(ROOT) / "evaluation_benchmark/scripts/eval_tasks2_26.py").is_file()
HAS_STACK = all(importlib.util.find_spec(m) is not None for m in ("robosuite", "mujoco", "bddl", "cv2", "scipy"))
needs_checkout = pytest.mark.skipif(not (HAS_CHECKOUT and HAS_STACK),
                                    reason=f"needs {ROOT_ENV} pointing at a RoboMemArena checkout and the LIBERO stack")


def test_card_tasks_are_the_bddl_stems_in_the_official_categories():
    names = [t.name for t in CARD.tasks]
    assert len(names) == 26 and names[0] == "1_cookies_tomato_basket" and names[-1] == "26_chocolate_pudding_cream"
    assert [t.attrs["task_id"] for t in CARD.tasks] == list(range(1, 27))
    assert Counter(t.category for t in CARD.tasks) == {"Sequence": 4, "Occlusion": 11, "Counting": 7, "Transferring": 4}
    assert sorted(t.attrs["task_id"] for t in CARD.tasks if t.attrs["fork_objects"]) == [4, 5, 11, 12, 13, 14, 17]
    assert sum(STAGES.values()) == sum(t.attrs["stages"] for t in CARD.tasks) == 103
    assert CARD.success == "at_end" and CARD.settle_steps == 10 and CARD.metric == "TSR"
    assert {t.episodes for t in CARD.tasks} == {51} and {t.max_steps for t in CARD.tasks} == {2500}
    assert CARD.key("4_drawer_butter", 0).seed == 50


def test_without_a_checkout_make_says_where_to_get_one(monkeypatch):
    monkeypatch.delenv(ROOT_ENV, raising=False)
    with pytest.raises(NotInstalled, match=ROOT_ENV):
        adapter.RoboMemArenaAdapter(SUITE).make("4_drawer_butter")
    with pytest.raises(NotInstalled, match="git clone https://github.com/OpenHelix-Team/RoboMemArena"):
        adapter.preflight(SUITE)


def test_a_directory_that_is_not_a_checkout_is_named(tmp_path):
    with pytest.raises(NotInstalled, match="is not a RoboMemArena checkout .*eval_common.py"):
        adapter.resolve_root(tmp_path)


def test_libero_config_points_into_the_fork(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    cfg = adapter._libero_config(tmp_path / "libero_fork") / "config.yaml"
    text = cfg.read_text()
    assert f"assets: {tmp_path / 'libero_fork' / 'libero' / 'assets'}" in text
    assert adapter._libero_config(tmp_path / "libero_fork") / "config.yaml" == cfg  # stable, rewritten only on change


@needs_checkout
def test_checkout_stage_checks_match_the_card():
    code = textwrap.dedent(f"""
        from pathlib import Path
        from memarena.adapters.robomemarena import import_checkout
        from memarena.cards.robomemarena import STAGES
        mods = import_checkout(Path({ROOT!r}).resolve())
        got = {{n: len(mods["e26"]._task_specs(n)) for n in range(2, 27)}}
        got[1] = len(mods["task1"].STAGE_CHECKS)
        assert got == STAGES, got
        print("ok")
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and "ok" in proc.stdout, proc.stderr[-3000:]


@pytest.mark.sim
@needs_checkout
def test_real_episode_start_and_steps():
    """Task 4 (a fork-only cabinet) at a small render size: reset, two steps (~30 s on a CPU).

    A subprocess keeps the fork's ``libero`` out of this test session (LIBERO tests import another).
    """
    code = textwrap.dedent("""
        import numpy as np
        from memarena.cards.robomemarena import SUITE
        from memarena.adapters.robomemarena import RoboMemArenaAdapter
        a = RoboMemArenaAdapter(SUITE, render_hw=(128, 128))
        frames, instruction = a.reset(SUITE.card.key("4_drawer_butter", 0))
        assert instruction == "drawer butter", instruction
        f = frames[0]
        assert f.step == 0 and f.history_image.shape == (256, 256, 3) and f.proprio.shape == (8,)
        for _ in range(2):
            r = a.step(np.zeros(7, np.float32))
        assert (r.stages_done, r.stages_total, r.success, r.terminated) == (0, 9, False, False), r
        assert r.frames[0].step == 2
        a.close()
        print("ok")
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0 and "ok" in proc.stdout, proc.stderr[-3000:]


class _Spec:
    def __init__(self, name, check_fn):
        self.name, self.check_fn = name, check_fn


def _fake_modules(flags):
    """Stand-ins for the checkout's eval_task1_only / eval_tasks2_26 whose checks read ``flags``."""
    import types

    task1 = types.SimpleNamespace(STAGE_CHECKS=[("a", lambda env: flags["a"]), ("b", lambda env: flags["b"])])

    def update(obs, state):
        state["step_idx"] += 1

    e26 = types.SimpleNamespace(
        _task_specs=lambda n: [_Spec("x", lambda env, st, start: flags["x"]), _Spec("y", lambda env, st, start: flags["y"])],
        _build_initial_state=lambda env: {"step_idx": 0}, _update_state=update)
    return {"task1": task1, "e26": e26}


def test_stage_tracking_follows_the_official_loops():
    flags = dict(a=False, b=True, x=True, y=True)
    mods = _fake_modules(flags)
    one = adapter.StageTracker(mods, 1, env=None)  # task 1: every stage may complete in one step, in order
    one.update({})
    assert one.count == 0  # b holds but a, before it, does not
    flags["a"] = True
    one.update({})
    assert one.count == 2 and one.done == {"a": True, "b": True}
    later = adapter.StageTracker(mods, 4, env=None)  # tasks 2-26: at most one stage per step
    later.update({})
    assert later.count == 1 and later.done == {"x": True, "y": False}
    later.update({})
    assert later.count == 2 and later.state["step_idx"] == 2
