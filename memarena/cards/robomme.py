"""RoboMME: 16 Panda tasks in four memory categories (RoboMME/robomme_benchmark, Apache-2.0).

Read from RoboMME/robomme_benchmark at commit 598e3b4 (2026-07-17):

- Tasks and categories: ``readme.md`` (table "Tasks"); the ids are the ones
  ``src/robomme/env_record_wrapper/episode_config_resolver.py:_DEFAULT_TASK_LIST`` returns
  (``BenchmarkEnvBuilder.get_task_list()``), listed here by category as in the readme.
- Protocol: ``scripts/evaluation.py`` — ``BenchmarkEnvBuilder(env_id, dataset="test",
  action_space="joint_angle", max_steps=1300)``, every episode of the split
  (``get_episode_num()`` = 50 per task, ``readme.md``: "The val/test splits each have 50 episodes.
  All seeds are fixed"), success = ``info["status"] == "success"`` when the env terminates or
  truncates, ``status == "error"`` counted as a failure.
- Episode seeds and difficulties: ``src/robomme/env_metadata/test/record_dataset_<Task>_metadata.json``
  (``records[i] = {episode, seed, difficulty}``; seeds such as 510000, 510100, ... are not a formula,
  so they are not restated here). ``TaskSpec.attrs["split_sha256"]`` is the first 16 hex digits of
  the sha256 of ``json.dumps([[episode, seed, difficulty], ...], separators=(",", ":"))`` for that
  file; the adapter refuses an installed RoboMME whose split differs. ``EpisodeKey.seed`` is the
  episode's index in the split (``seed_base = 0``); the simulator seed is recorded in every step's
  ``info["robomme_seed"]``.
- ``attrs["conditioning_video"]``: the task's ``task_list`` has entries with ``"demonstration": True``
  (``src/robomme/robomme_env/<Task>.py``), so ``reset`` plans and renders a demonstration video first.
- Control rate: ManiSkill's default ``control_freq`` = 20 Hz (no task overrides ``sim_config``);
  front camera ``base_camera`` 256x256, fov pi/2 (``<Task>.py:_default_sensor_configs``).
- Memory configuration: the paper's Table "Per-benchmark instantiation" (front history camera,
  wrist current camera, T_w = 60 s, f_v = 2 fps, H = 30, d_a = 8).
"""

from memarena.suites import MemoryConfig, ProtocolCard, ReportLayout, SuiteSpec, TaskSpec

CATEGORIES = {
    "Counting": ("BinFill", "PickXtimes", "SwingXtimes", "StopCube"),
    "Permanence": ("VideoUnmask", "VideoUnmaskSwap", "ButtonUnmask", "ButtonUnmaskSwap"),
    "Reference": ("PickHighlight", "VideoRepick", "VideoPlaceButton", "VideoPlaceOrder"),
    "Imitation": ("MoveCube", "InsertPeg", "PatternLock", "RouteStick"),
}
# Tasks driven by the Panda stick (no gripper): they need RoboMME's ManiSkill fork (see the adapter).
STICK_TASKS = ("PatternLock", "RouteStick")
MAX_STEPS = 1300
EPISODES = 50
SPLIT = "test"

_SPLIT_SHA256 = {
    "BinFill": "ce0ff73b760e6f64", "PickXtimes": "043155769617d8b0", "SwingXtimes": "563e974bb6b6f14e",
    "StopCube": "9a2b1218df5d1162", "VideoUnmask": "8ca293385527a65d", "VideoUnmaskSwap": "fc722c4034223198",
    "ButtonUnmask": "a5fcccc94c4b2a0e", "ButtonUnmaskSwap": "e51dfa70ab3679dc", "PickHighlight": "5cf1886dea334a67",
    "VideoRepick": "2c7a97d7aa2b0182", "VideoPlaceButton": "32371a266f31910d", "VideoPlaceOrder": "b7b1d4325b84823e",
    "MoveCube": "2b364130f2479d23", "InsertPeg": "a49f0a4b1b43822a", "PatternLock": "eaafcd5feaac69c3",
    "RouteStick": "c5a55f989cbc2f0e",
}
_CONDITIONING_VIDEO = {"VideoUnmask", "VideoUnmaskSwap", "VideoRepick", "VideoPlaceButton", "VideoPlaceOrder",
                       "MoveCube", "InsertPeg", "PatternLock", "RouteStick"}

CARD = ProtocolCard(
    name="robomme",
    title="RoboMME",
    version="2",
    tasks=tuple(
        TaskSpec(name, category, max_steps=MAX_STEPS, episodes=EPISODES,
                 attrs={"split": SPLIT, "split_sha256": _SPLIT_SHA256[name],
                        "conditioning_video": name in _CONDITIONING_VIDEO, "stick": name in STICK_TASKS})
        for category, names in CATEGORIES.items() for name in names
    ),
    seed_base=0,
    success="once",
    metric="success_rate",
    aggregation="mean_over_tasks",
    control_hz=20.0,
    source="RoboMME/robomme_benchmark@598e3b4: scripts/evaluation.py, readme.md, "
           "src/robomme/env_record_wrapper/episode_config_resolver.py, src/robomme/env_metadata/test/*.json",
)

MEMORY = MemoryConfig(
    history_camera="front",
    current_cameras=("wrist",),
    window_s=60.0,
    video_fps=2.0,
    control_hz=20.0,
    horizon=30,
    action_dim=8,
    execute_steps=30,
    embodiment="Franka Panda, single arm, absolute joint-angle control (7 joints + gripper)",
)

INSTALL_HINT = ("install RoboMME from a checkout of RoboMME/robomme_benchmark beside the shared stack: "
                "`.venv/bin/pip install --no-deps -e <checkout>` (see docs/suites-external.md)")

SUITE = SuiteSpec(
    card=CARD,
    memory=MEMORY,
    adapter="memarena.adapters.robomme:RoboMMEAdapter",
    requires=("robomme", "mani_skill", "sapien"),
    install_hint=INSTALL_HINT,
    report=ReportLayout(
        label="RoboMME", order=2, tables=("tab:robomme-full", "tab:robomme"), headline=("tab:robomme", "AVG"),
        task_columns={"tab:robomme-full": {
            "BinFill": "BinFill", "PickXtimes": "PickX", "SwingXtimes": "SwingX", "StopCube": "StopC",
            "VideoUnmask": "V-Umsk", "ButtonUnmask": "B-Umsk", "VideoUnmaskSwap": "V-UmskS",
            "ButtonUnmaskSwap": "B-UmskS", "PickHighlight": "PickHL", "VideoRepick": "V-Repk",
            "VideoPlaceButton": "V-PlcB", "VideoPlaceOrder": "V-PlcO", "MoveCube": "MoveC", "InsertPeg": "InsPeg",
            "PatternLock": "PatLock", "RouteStick": "RouteS"}}),
)
