"""MIKASA-Robo through memarena: the cards against the package, the adapter on a real env, the runner.

Real episodes cost ~5-9 s of env creation plus ~7 steps/s on the CPU renderer, so this module builds
three envs in all (one adapter, one per runner actor) and runs short RememberColor3 episodes.
"""

from __future__ import annotations

import numpy as np
import pytest
from sims import NEEDS_MIKASA

pytestmark = NEEDS_MIKASA

TASK = "RememberColor3-VLA-v0"


@pytest.fixture(scope="module")
def registered() -> dict[str, int]:
    import mikasa_robo_suite.vla.memory_envs  # noqa: F401
    from mani_skill.utils.registration import REGISTERED_ENVS

    return {k: v.max_episode_steps for k, v in REGISTERED_ENVS.items() if k.endswith("-VLA-v0")}


@pytest.fixture(scope="module")
def adapter():
    from memarena.adapters.mikasa import MikasaAdapter

    from memarena.registry import SUITES

    a = MikasaAdapter(SUITES.get("mikasa"))
    yield a
    a.close()


def test_cards_match_the_registered_envs(registered):
    from memarena.cards.mikasa import CARD, SEED_BASE, VLA_CARD, split_of

    for card in (CARD, VLA_CARD):
        for task in card.tasks:
            assert registered[task.name] == task.max_steps, task.name
            assert task.attrs["split"] == split_of(task.max_steps)
    assert len(VLA_CARD.tasks) == 93 and {t.episodes for t in VLA_CARD.tasks} == {50}
    assert [t.name for t in CARD.tasks] == ["ShellGameTouch-VLA-v0", "InterceptMedium-VLA-v0", "RememberColor3-VLA-v0",
                                            "RememberColor5-VLA-v0", "RememberColor9-VLA-v0"]
    assert CARD.key(TASK, 3).seed == VLA_CARD.key(TASK, 3).seed == SEED_BASE + 3
    left_out = set(registered) - {t.name for t in VLA_CARD.tasks}
    assert left_out == {"BatteriesCheckerEasy-15-VLA-v0", "BatteriesCheckerHard-9-VLA-v0",
                        "BatteriesCheckerHard-12-VLA-v0", "BatteriesCheckerHard-15-VLA-v0"}


def test_action_spec_per_control_mode():
    from memarena.adapters.mikasa import MikasaAdapter

    from memarena.errors import UnknownName
    from memarena.registry import SUITES

    spec = SUITES.get("mikasa")
    assert MikasaAdapter(spec).action_spec.dim == 7
    assert MikasaAdapter(spec, control_mode="pd_joint_pos").action_spec.dim == 8
    with pytest.raises(UnknownName):
        MikasaAdapter(spec, control_mode="pd_ee_pose_typo")


def test_shell_game_without_ycb_is_a_clear_assets_error(adapter):
    from memarena.adapters.mikasa import missing_assets

    from memarena.errors import AssetsMissing

    if missing_assets("ShellGameTouch-VLA-v0") is None:
        pytest.skip("the YCB asset pack is installed here")
    with pytest.raises(AssetsMissing, match=r"ycb.*download_asset ycb.*MS_ASSET_DIR"):
        adapter.make("ShellGameTouch-VLA-v0")


def test_lamp_tasks_name_the_missing_bulb_mesh():
    from memarena.adapters.mikasa import BULB_FILE, missing_assets

    problem = missing_assets("TimedTransferEasy-VLA-v0")
    if problem is None:
        pytest.skip(f"{BULB_FILE} is installed here")
    assert BULB_FILE in str(problem) and "MIKASA-Robo checkout" in str(problem)
    assert missing_assets(TASK) is None


def test_real_frames_render_and_carry_the_answer(adapter, tmp_path):
    from memarena.registry import SUITES

    card = SUITES.get("mikasa").card
    adapter.make(TASK)
    frames, instruction = adapter.reset(card.key(TASK, 0))
    assert "color" in instruction
    f = frames[0]
    assert f.history_image.shape == (128, 128, 3) and f.history_image.dtype == np.uint8
    assert f.current_images["wrist"].shape == (128, 128, 3) and f.proprio.shape == (7,)
    path = tmp_path / "history.png"
    import cv2

    assert cv2.imwrite(str(path), f.history_image[..., ::-1])
    saved = cv2.imread(str(path))
    assert saved is not None and saved.mean() > 20, "the overhead camera rendered a black frame"
    assert f.current_images["wrist"].mean() > 20
    p = f.privileged
    assert int(p["oracle_info"]) in (0, 1, 2) and p["tcp_pose"].shape == (7,) and "cube_0" in p["actors"]
    assert f.public().privileged == {}
    step = adapter.step(np.zeros(7, np.float32))
    assert len(step.frames) == 1 and step.frames[0].step == 1 and not step.success


def test_oracle_succeeds_and_zero_fails_on_the_same_key(tmp_path):
    from memarena.run import results
    from memarena.run.runner import RunConfig, run

    rows = {}
    for actor in ("oracle", "zero"):
        summary = run(RunConfig(suite="mikasa", actor=actor, tasks=(TASK,), episodes=1, output=tmp_path))
        rows[actor] = results.read_run(summary.run_dir)[0].iloc[0]
    oracle, zero = rows["oracle"], rows["zero"]
    assert oracle["episode_id"] == zero["episode_id"] and oracle["seed"] == 4242424242
    assert oracle["status"] == zero["status"] == results.STATUS_OK
    assert bool(oracle["success"]) and oracle["termination_reason"] == "success" and oracle["steps"] < 25
    assert not bool(zero["success"]) and zero["steps"] == 25
