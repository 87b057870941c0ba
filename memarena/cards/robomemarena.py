"""RoboMemArena: 26 long-horizon Franka tasks on a LIBERO fork (OpenHelix-Team/RoboMemArena).

Read from OpenHelix-Team/RoboMemArena at commit 9833a7d (2026-05-28):

- Task names are the BDDL stems of ``bddl/<n>_<name>.bddl`` (identical copies in
  ``evaluation_benchmark/bddl/``, which the evaluation scripts read); ``attrs["task_id"]`` is ``n``.
- Categories: ``evaluation_benchmark/async_vlm26_reference/fullvlm_v2_26_memory_tasks.json``
  (``tasks[i].suite``; the same file under ``reference_evaluation/tasks2_26_vlm5_reference/``).
- Stages (``attrs["stages"]``, the CSR denominator): task 1 ``STAGE_CHECKS`` in
  ``evaluation_benchmark/scripts/eval_task1_only.py``; tasks 2-26 ``_task_specs(task_id)`` in
  ``evaluation_benchmark/scripts/eval_tasks2_26.py``. The adapter runs those check functions from the
  user's checkout and refuses a checkout whose stage count differs.
- Metrics (``evaluation_benchmark/docs/task_evaluation_code_guide.md`` section 6, ``eval_common.py``):
  TSR = the repository's final BDDL-goal predicate (``eval_common.check_goal_success``; task 6 uses
  ``eval_tasks2_26._goal_override_check``) evaluated when the episode ends, hence ``success="at_end"``.
  This is the code's definition, not the paper's "all stages satisfied" (issue #8); rows carry
  ``stages_done/stages_total`` too, so the all-stages rate can be computed from them. CSR = mean of
  ``stages_done / stages_total`` (stages are checked in order, at most one per step for tasks 2-26).
  An episode ends early when every stage is done (the official loop breaks there).
- Control: ``OffScreenRenderEnv(..., control_freq=20, ignore_done=True, reward_shaping=True,
  initialization_noise=None)``, 10 wait steps of ``[0]*6 + [-1]`` before the policy acts
  (``--num-steps-wait 10``), seeds ``seed + episode`` (``eval_common.run_eval``, ``eval_tasks2_26.py``).
- Trials, step limit and first seed are not fixed by the repository: its scripts default to
  1 trial / 3,000 steps / seed 100 (``eval_tasks2_26.py``), 10 trials / 2,000 steps / seed 100
  (``eval_task1_only.py``) and 1 trial / 2,000 steps / seed 104 (``reference_evaluation/
  tasks2_26_vlm5_reference/run_tasks2_26_vlm_vla_csr_tsr.sh``). This card follows the leaderboard
  protocol the SimpleMemVLA paper evaluates under ("51 rollouts per task", Appendix "Benchmarks and
  metrics") with the limits of ``wadeKeith/SimpleMemVLA:scripts/eval_robomemarena.sh``
  (TRIALS=51, SEED=50, MAX_STEPS=2500).
- ``attrs["fork_objects"]``: objects only the repository's LIBERO fork registers
  (``evaluation_benchmark/libero_fork/libero/envs/objects/articulated_objects.py:WoodenCabinetTallBottom``,
  used by the BDDLs of tasks 4, 5, 11, 12, 13, 14, 17).

The repository carries no licence, so nothing of it is shipped: the adapter reads the user's checkout
(adapter option ``root`` or ``MEMARENA_ROBOMEMARENA_ROOT``).
"""

from memarena.suites import MemoryConfig, ProtocolCard, ReportLayout, SuiteSpec, TaskSpec

STEMS = (
    "1_cookies_tomato_basket", "2_butter_popcorn_basket", "3_cream_pudding_basket", "4_drawer_butter",
    "5_butter_middle_drawer", "6_pour_tomato_sauce_into_bowl_drainer", "7_pour_tomato_sauce_into_frypan",
    "8_pick_chocolate_in_frypan_pour_tomato_sauce_twice",
    "9_pick_butter_in_frypan_pour_tomato_sauce_twice_and_place_tomato_sauce_in_bowl_drainer",
    "10_pour_wine_bottle_into_mug", "11_cookies_top_butter_middle", "12_cookies_chocolate_middle_drawer",
    "13_butter_cookies_middle_drawer", "14_cookies_chocolate_drawers", "15_butter_milk_frypan",
    "16_pour_milk_in_red_coffee_mug_twice_and_place_milk_in_bowl_drainer", "17_butter_chocolate_middle_drawer",
    "18_chocolate_butter_cabinet", "19_tomato_milk_orange_cabinet", "20_cookies_chocolate_microwave",
    "21_butter_chocolate_microwave", "22_pour_tomato_cookies_microwave", "23_cream_popcorn_microwave",
    "24_cookies_popcorn_microwave", "25_butter_cream", "26_chocolate_pudding_cream",
)
CATEGORY_OF = {
    **{n: "Sequence" for n in (1, 2, 3, 22)},
    **{n: "Occlusion" for n in (4, 5, 11, 12, 13, 14, 17, 20, 21, 23, 24)},
    **{n: "Counting" for n in (6, 7, 8, 9, 10, 15, 16)},
    **{n: "Transferring" for n in (18, 19, 25, 26)},
}
STAGES = {1: 2, 2: 2, 3: 2, 4: 9, 5: 9, 6: 3, 7: 3, 8: 4, 9: 4, 10: 3, 11: 6, 12: 4, 13: 4, 14: 6, 15: 4,
          16: 3, 17: 4, 18: 2, 19: 3, 20: 4, 21: 4, 22: 6, 23: 4, 24: 4, 25: 2, 26: 2}
FORK_OBJECTS = {n: ("WoodenCabinetTallBottom",) for n in (4, 5, 11, 12, 13, 14, 17)}
MAX_STEPS = 2500
TRIALS = 51
ROOT_ENV = "MEMARENA_ROBOMEMARENA_ROOT"


def _task(stem: str) -> TaskSpec:
    n = int(stem.split("_", 1)[0])
    return TaskSpec(stem, CATEGORY_OF[n], max_steps=MAX_STEPS, episodes=TRIALS,
                    attrs={"task_id": n, "stages": STAGES[n], "fork_objects": list(FORK_OBJECTS.get(n, ()))})


CARD = ProtocolCard(
    name="robomemarena",
    title="RoboMemArena",
    version="2",
    tasks=tuple(_task(s) for s in STEMS),
    seed_base=50,
    settle_steps=10,
    success="at_end",
    metric="TSR",
    aggregation="mean_over_tasks (TSR = final-goal predicate at episode end; CSR = mean stages_done/stages_total)",
    control_hz=20.0,
    source="OpenHelix-Team/RoboMemArena@9833a7d: evaluation_benchmark/scripts/eval_tasks2_26.py, eval_task1_only.py, "
           "eval_common.py, async_vlm26_reference/fullvlm_v2_26_memory_tasks.json; trials/limits: "
           "wadeKeith/SimpleMemVLA:scripts/eval_robomemarena.sh",
)

MEMORY = MemoryConfig(
    history_camera="agentview",
    current_cameras=("wrist",),
    window_s=126.0,
    video_fps=1.0,
    control_hz=20.0,
    horizon=16,
    action_dim=7,
    execute_steps=10,
    embodiment="Franka Panda, single arm, delta end-effector (OSC) control + gripper",
)

INSTALL_HINT = (f"git clone https://github.com/OpenHelix-Team/RoboMemArena <dir> and set {ROOT_ENV}=<dir> "
                "(the LIBERO stack comes from scripts/install/libero.sh; see docs/suites-external.md)")

SUITE = SuiteSpec(
    card=CARD,
    memory=MEMORY,
    adapter="memarena.adapters.robomemarena:RoboMemArenaAdapter",
    requires=("robosuite", "mujoco", "bddl", "cv2", "scipy", "imageio", "tqdm"),
    install_hint=INSTALL_HINT,
    report=ReportLayout(
        label="RoboMemArena", order=4, tables=("tab:robomemarena",), headline=("tab:robomemarena", "Average/TSR"),
        category_columns={"tab:robomemarena": {
            c: (f"{c}/TSR", f"{c}/CSR") for c in ("Transferring", "Occlusion", "Counting", "Sequence")}}),
)
