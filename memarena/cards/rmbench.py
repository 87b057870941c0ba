"""RMBench: ten memory-dependent bimanual tasks on RoboTwin 2.0 (RoboTwin-Platform/RMBench, MIT).

Read from RoboTwin-Platform/RMBench at commit 57ee09c (2026-04-19):

- Tasks: the env modules ``envs/<task>.py`` (class = module name); M(1)/M(n) grouping from
  ``TASK_NAMES`` in ``policy/Mem-0/scripts/hdf5_to_lerobot/M1_dataset_to_lerobot.py`` and
  ``Mn_dataset_to_lerobot.py``. ``task_config/_eval_step_limit.yml`` also lists classify_blocks,
  storage_blocks and place_object_box, which have no env code and are not tasks here.
- Step limits: ``task_config/_eval_step_limit.yml`` (one step = one ``Base_Task.take_action`` call;
  ``envs/_base_task.py`` loads it when ``eval_mode`` is set).
- Protocol: ``script/eval_policy.py`` — configuration ``task_config/demo_clean.yml`` ("In RMBench, we
  always use demo_clean setting", ``README.md``), ``test_num = 100`` episodes per task, candidate
  seeds from ``100000 * (1 + seed)`` with ``--seed 0``; a candidate is used only when the scripted
  expert (``play_once``) plans and ``check_success()`` holds, otherwise the next seed is tried.
  Success: ``TASK_ENV.eval_success`` (``check_success()`` after every physics sub-step of
  ``take_action``), success-once. Partial score: ``TASK_ENV.max_reward`` (reported as "Reward").
- Instruction: one of ``generate_episode_descriptions(task, [episode_info], 100)[0][instruction_type]``
  drawn with ``np.random.choice`` after ``setup_demo``; ``instruction_type: unseen`` is what
  ``policy/Your_Policy/deploy_policy.yml`` (and Mem-0, ACT, DP3, pi05, ...) set.
- Control rate: the demonstrations save one frame every ``save_freq: 15`` physics steps at 250 Hz
  (``demo_clean.yml``, ``envs/_base_task.py:setup_scene``), about 16.7 Hz; a ``take_action`` lasts as
  long as its TOPP trajectory, so the rate is nominal.
- Averages exclude Place-Mat (SimpleMemVLA paper, Table "RMBench": "No prior VLA reports Place-Mat").

Seeds: ``EpisodeKey.seed = 100000 + i`` is the episode's slot; the simulator seed is the ``i``-th
expert-solvable candidate at or after 100000, found by running the expert once and kept in a seed
cache (``~/.cache/memarena/rmbench_seeds/<task>.json``); every step's ``info["sim_seed"]`` records it.
"""

from memarena.suites import MemoryConfig, ProtocolCard, ReportLayout, SuiteSpec, TaskSpec

_TASKS = (
    ("observe_and_pickup", "M(1)", 250),
    ("rearrange_blocks", "M(1)", 700),
    ("put_back_block", "M(1)", 500),
    ("swap_blocks", "M(1)", 1000),
    ("swap_T", "M(1)", 600),
    ("battery_try", "M(n)", 1000),
    ("blocks_ranking_try", "M(n)", 3500),
    ("cover_blocks", "M(n)", 1500),
    ("press_button", "M(n)", 1500),
    ("place_block_mat", "M(n)", 1500),
)
FIRST_SEED = 100000
EPISODES = 100
TASK_CONFIG = "demo_clean"
INSTRUCTION_TYPE = "unseen"
ROOT_ENV = "MEMARENA_RMBENCH_ROOT"

CARD = ProtocolCard(
    name="rmbench",
    title="RMBench",
    version="2",
    tasks=tuple(
        TaskSpec(name, cat, max_steps=steps, episodes=EPISODES,
                 attrs={"in_average": name != "place_block_mat", "task_config": TASK_CONFIG,
                        "instruction_type": INSTRUCTION_TYPE})
        for name, cat, steps in _TASKS
    ),
    seed_base=FIRST_SEED,
    success="once",
    metric="success_rate",
    aggregation="mean_over_tasks_excluding_place_block_mat",
    control_hz=250.0 / 15.0,
    source="RoboTwin-Platform/RMBench@57ee09c: task_config/_eval_step_limit.yml, script/eval_policy.py, "
           "task_config/demo_clean.yml, policy/Mem-0/scripts/hdf5_to_lerobot/M1_/Mn_dataset_to_lerobot.py",
)

MEMORY = MemoryConfig(
    history_camera="head",
    current_cameras=("left_wrist", "right_wrist"),
    window_s=60.0,
    video_fps=2.0,
    control_hz=250.0 / 15.0,
    horizon=30,
    action_dim=14,
    execute_steps=30,
    embodiment="Aloha-AgileX, bimanual, absolute joint positions (6 joints + gripper per arm)",
)

INSTALL_HINT = (f"clone RoboTwin-Platform/RMBench, run its script/_install.sh (cuRobo, patched sapien/mplib) and "
                f"script/_download_assets.sh, set {ROOT_ENV}=<checkout>; needs an NVIDIA GPU (see docs/suites-external.md)")

SUITE = SuiteSpec(
    card=CARD,
    memory=MEMORY,
    adapter="memarena.adapters.rmbench:RMBenchAdapter",
    requires=("sapien", "mplib", "toppra", "transforms3d", "torch"),
    install_hint=INSTALL_HINT,
    report=ReportLayout(
        label="RMBench", order=1, tables=("tab:rmbench",), headline=("tab:rmbench", "Overall"),
        task_columns={"tab:rmbench": {
            "observe_and_pickup": "Obs&PU", "rearrange_blocks": "Rearr.", "put_back_block": "PutBack",
            "swap_blocks": "SwapB", "swap_T": "SwapT", "battery_try": "Battery", "blocks_ranking_try": "Rank.",
            "cover_blocks": "Cover", "press_button": "Press", "place_block_mat": "Place-Mat"}}),
)
