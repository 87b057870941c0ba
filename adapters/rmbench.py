"""RMBench (RoboTwin-Platform/RMBench, RoboTwin 2.0 / SAPIEN + cuRobo) behind memarena's episode API.

Runs the user's checkout (adapter option ``root``, else ``MEMARENA_RMBENCH_ROOT``) exactly as its
``script/eval_policy.py`` and ``policy/Your_Policy/deploy_policy.py`` drive it: the task object is
``envs.<task>.<task>()``; its arguments are ``task_config/demo_clean.yml`` plus the embodiment and
camera entries ``eval_policy.main`` adds, with ``eval_mode=True`` (loads the step limit) and no
evaluation video. Per episode ``setup_demo(now_ep_num=i, seed=s, is_test=True, **args)``, the
instruction drawn as the official loop draws it, then one ``take_action(action, action_type="qpos")``
and one ``get_obs()`` per memarena step (the deploy template's loop).

Seeds (the official expert check): episode ``i`` runs the ``i``-th candidate seed ``s >= 100000`` on
which the scripted expert succeeds (``setup_demo``, ``play_once``, ``close_env``, then ``plan_success
and check_success()``; an ``UnStableError`` or any exception skips the seed). Found seeds and the
expert's ``episode_info["info"]`` (the instruction placeholders) go to the seed cache
``<seed_cache_dir>/<task>.json`` (default ``~/.cache/memarena/rmbench_seeds``), written atomically,
so later evaluations need not rerun the expert; with ``search_seeds=False`` an episode missing from
the cache raises instead. :func:`seed_cache_path` / :func:`read_seed_cache` expose the file.

Frames (one per ``take_action``; nominal 250/15 Hz, ``t = step * 15 / 250``; the simulated time of a
step is its TOPP trajectory's length): ``history_image`` = ``head_camera``, ``current_images`` =
``left_wrist`` (``left_camera``) and ``right_wrist`` (``right_camera``), each (240, 320, 3) uint8
(``LargeView``); ``proprio`` = ``joint_action.vector`` (14 float32: left 6 joints rad, left gripper
[0, 1], right 6 joints, right gripper). ``privileged``: ``endpose`` (both end-effector poses and
grippers). Action: the same 14-D layout, absolute, ``take_action(..., "qpos")``.

Scores: ``success`` = ``TASK_ENV.eval_success`` (latched inside ``take_action``); ``info["max_reward"]``
= the task's partial score ``TASK_ENV.max_reward`` (the official "Reward"); ``stages_done/total``
from the tasks with explicit stage counters (:data:`STAGE_COUNTERS`), 0/0 elsewhere.

Non-obvious behaviours:
    - RMBench needs an NVIDIA GPU: ``envs/robot/robot.py`` imports ``CuroboPlanner`` unconditionally
      and ``Robot.set_planner`` builds cuRobo planners on CUDA; ``setup_scene`` renders with SAPIEN's
      ray-tracing shader. ``make`` checks the checkout, its assets, the packages and CUDA before
      importing any of it, and raises :class:`~memarena.errors.RenderingUnavailable` (no CUDA
      device), :class:`~memarena.errors.NotInstalled` (packages, checkout) or
      :class:`~memarena.errors.AssetsMissing` (Hugging Face assets), listing everything missing.
    - Its stack pins sapien 3.0.0b1, mplib 0.2.1 (both patched by ``script/_install.sh``) and
      torch 2.4.1: it cannot share an environment with ManiSkill 3.0.1 (MIKASA, RoboMME); install
      memarena into RMBench's own environment.
    - The checkout's code uses paths relative to its root (``./task_config``, ``./assets``), so every
      call into it runs with the working directory set to the root (restored afterwards), and the
      root, ``policy/`` and ``description/utils`` are put on ``sys.path`` as ``eval_policy.py`` does.
    - observe_and_pickup fails an episode whose arms move during its first 20 ``check_success``
      calls (the observation phase); that is task logic, kept.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from memarena.cards.rmbench import FIRST_SEED, INSTALL_HINT, ROOT_ENV
from memarena.doctor import Check
from memarena.episode import ActionSpec, EpisodeKey, Frame, StepResult
from memarena.errors import AssetsMissing, NotInstalled, RenderingUnavailable, UsageError
from memarena.suites import SuiteSpec

ACTION_SPEC = ActionSpec(dim=14, control_mode="qpos_bimanual_abs", low=-3.2, high=3.2)
PROPRIO_LAYOUT = tuple(f"left_joint{i}_rad" for i in range(1, 7)) + ("left_gripper",) + tuple(
    f"right_joint{i}_rad" for i in range(1, 7)) + ("right_gripper",)
# task -> (attribute of the task object counting completed stages, number of stages)
STAGE_COUNTERS = {"put_back_block": ("stage_id", 2), "rearrange_blocks": ("stage_id", 2),
                  "cover_blocks": ("current_state_pointer", 6)}
CAMERAS = {"history": "head_camera", "left_wrist": "left_camera", "right_wrist": "right_camera"}
REQUIRED = ("envs/_base_task.py", "script/eval_policy.py", "task_config/demo_clean.yml",
            "task_config/_eval_step_limit.yml", "description/utils/generate_episode_instructions.py")
ASSETS = ("assets/embodiments/aloha-agilex/config.yml", "assets/objects")
PINS = {"sapien": "3.0.0b1", "mplib": "0.2.1"}
DOWNLOAD = "cd <checkout> && bash script/_download_assets.sh (Hugging Face dataset TianxingChen/RMBench)"
SEED_CACHE_VERSION = 1


def resolve_root(root: str | os.PathLike | None) -> Path:
    given = root or os.environ.get(ROOT_ENV)
    if not given:
        raise NotInstalled(f"RMBench needs a checkout of RoboTwin-Platform/RMBench: {INSTALL_HINT}")
    path = Path(given).expanduser().resolve()
    missing = [p for p in REQUIRED if not (path / p).exists()]
    if missing:
        raise NotInstalled(f"{path} is not an RMBench checkout (missing {', '.join(missing)}); {INSTALL_HINT}")
    return path


def _version(dist: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return None


def cuda_device() -> str | None:
    """The first CUDA device's name, or None (torch absent or no device)."""
    try:
        import torch
    except ImportError:
        return None
    return torch.cuda.get_device_name(0) if torch.cuda.is_available() else None


def problems(root: Path) -> tuple[list[str], list[str], list[str]]:
    """(no-GPU, missing-package, missing-asset) problems of this machine for the checkout at ``root``."""
    gpu = [] if cuda_device() else ["no CUDA device (cuRobo motion planning and SAPIEN ray tracing need an NVIDIA GPU)"]
    pkgs = []
    if importlib.util.find_spec("curobo") is None:
        pkgs.append("cuRobo (`import curobo`; script/_install.sh builds NVlabs/curobo v0.7.8 into envs/curobo)")
    for dist, want in PINS.items():
        got = _version(dist)
        if got != want:
            pkgs.append(f"{dist}=={want} (found {got or 'none'}; script/_install.sh patches it)")
    assets = [p for p in ASSETS if not (root / p).exists()]
    return gpu, pkgs, [f"{root / p}" for p in assets]


# ---- the seed cache -----------------------------------------------------------------------------

def seed_cache_path(task: str, cache_dir: str | os.PathLike | None = None) -> Path:
    default = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "memarena" / "rmbench_seeds"
    base = Path(cache_dir) if cache_dir else default
    return base / f"{task}.json"


def read_seed_cache(path: Path, task: str, task_config: str) -> dict[str, Any]:
    """The cache ``{"solvable": [{"seed", "info"}...], "next_candidate"}``, or a fresh one."""
    fresh = {"version": SEED_CACHE_VERSION, "task": task, "task_config": task_config, "first_seed": FIRST_SEED,
             "next_candidate": FIRST_SEED, "solvable": []}
    if not path.is_file():
        return fresh
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise UsageError(f"RMBench seed cache {path} is unreadable ({exc}); delete it to search the seeds again") from exc
    if (data.get("version"), data.get("task"), data.get("task_config"), data.get("first_seed")) != (
            SEED_CACHE_VERSION, task, task_config, FIRST_SEED):
        raise UsageError(f"RMBench seed cache {path} belongs to another task/config ({data.get('task')}, "
                         f"{data.get('task_config')}, first seed {data.get('first_seed')}); delete it")
    return data


def write_seed_cache(path: Path, data: dict[str, Any]) -> None:
    """Atomic write; a concurrent writer's longer list wins (both searched the same candidates in order)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.is_file():
        with contextlib.suppress(OSError, ValueError):
            other = json.loads(path.read_text())
            if len(other.get("solvable", ())) > len(data["solvable"]):
                return
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=1, default=str))
    tmp.replace(path)


@contextlib.contextmanager
def _in_dir(path: Path):
    old = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)


class RMBenchAdapter:
    """One RMBench task object at a time from the user's checkout; see the module docstring."""

    action_spec = ACTION_SPEC
    proprio_layout = PROPRIO_LAYOUT

    def __init__(self, suite: SuiteSpec, root: str | None = None, seed_cache_dir: str | None = None,
                 search_seeds: bool = True, instruction_type: str | None = None):
        self.suite, self.root_option = suite, root
        self.seed_cache_dir, self.search_seeds = seed_cache_dir, bool(search_seeds)
        self.instruction_type = instruction_type
        self.env: Any = None
        self.task: str | None = None
        self._live = False
        self._step = 0

    # ---- lifecycle ---------------------------------------------------------------------------
    def make(self, task: str) -> None:
        spec = self.suite.card.task(task)
        self.close()
        root = resolve_root(self.root_option)
        gpu, pkgs, assets = problems(root)
        everything = "; ".join(gpu + pkgs + ([f"assets: {', '.join(assets)}"] if assets else []))
        if gpu:
            raise RenderingUnavailable(f"RMBench cannot run on this machine: {everything}. {INSTALL_HINT}")
        if pkgs:
            raise NotInstalled(f"RMBench's simulator stack is incomplete: {everything}. {INSTALL_HINT}")
        if assets:
            raise AssetsMissing(f"RMBench assets ({', '.join(assets)})", DOWNLOAD)
        self.root = root
        self.task_config = spec.attrs.get("task_config", "demo_clean")
        self.itype = self.instruction_type or spec.attrs.get("instruction_type", "unseen")
        for p in (root / "description/utils", root / "policy", root / "script", root):
            if str(p) not in sys.path:
                sys.path.insert(0, str(p))
        with _in_dir(root):
            self._ep = importlib.import_module("eval_policy")  # script/eval_policy.py, for its helpers
            self.env = getattr(importlib.import_module(f"envs.{task}"), task)()  # eval_policy.class_decorator
            self.args = self._setup_args(task)
        self.task = task
        self._cache_path = seed_cache_path(task, self.seed_cache_dir)
        self._cache = read_seed_cache(self._cache_path, task, self.task_config)

    def reset(self, key: EpisodeKey) -> tuple[list[Frame], str]:
        if self.env is None or key.task != self.task:
            self.make(key.task)
        entry = self._solvable(key.episode_index)
        self._end_episode()
        with _in_dir(self.root):
            self.env.setup_demo(now_ep_num=key.episode_index, seed=int(entry["seed"]), is_test=True, **self.args)
            self._live = True
            descriptions = self._gen([entry["info"]])
            instruction = str(np.random.choice(descriptions[0][self.itype]))
            self.env.set_instruction(instruction=instruction)
            obs = self.env.get_obs()
        self._seed, self._step = int(entry["seed"]), 0
        return [self._frame(obs)], instruction

    def step(self, action: np.ndarray) -> StepResult:
        with _in_dir(self.root):
            self.env.take_action(np.asarray(action, np.float64), action_type="qpos")
            obs = self.env.get_obs()
        self._step += 1
        done, total = self._stages()
        return StepResult(frames=[self._frame(obs)], success=bool(self.env.eval_success), stages_done=done,
                          stages_total=total, truncated=self.env.take_action_cnt >= (self.env.step_lim or 10**9),
                          info={"max_reward": float(self.env.max_reward), "sim_seed": self._seed})

    def close(self) -> None:
        self._end_episode(clear_cache=True)
        self.env, self.task = None, None

    # ---- internals ---------------------------------------------------------------------------------
    def _end_episode(self, clear_cache: bool = False) -> None:
        if self._live and self.env is not None:
            self._live = False
            with contextlib.suppress(Exception), _in_dir(self.root):
                self.env.close_env(clear_cache=clear_cache)

    def _gen(self, infos: list[dict]) -> Any:
        from generate_episode_instructions import generate_episode_descriptions

        return generate_episode_descriptions(self.task, infos, 100)

    def _setup_args(self, task: str) -> dict[str, Any]:
        """``eval_policy.main``'s argument dict for ``task`` (no policy, no video, eval mode)."""
        import yaml
        from envs import CONFIGS_PATH

        ep = self._ep
        args = yaml.safe_load(Path(f"./task_config/{self.task_config}.yml").read_text())
        args.update(task_name=task, task_config=self.task_config, ckpt_setting="memarena", policy_name="memarena",
                    eval_mode=True, render_freq=0, eval_video_log=False)
        embodiments = yaml.safe_load(Path(CONFIGS_PATH, "_embodiment_config.yml").read_text())
        cameras = yaml.safe_load(Path(CONFIGS_PATH, "_camera_config.yml").read_text())
        head = args["camera"]["head_camera_type"]
        args["head_camera_h"], args["head_camera_w"] = cameras[head]["h"], cameras[head]["w"]
        kinds = args["embodiment"]
        if len(kinds) != 1:
            raise UsageError(f"RMBench's {self.task_config} must name one embodiment "
                             f"(demo_clean: aloha-agilex), got {kinds}")
        robot = embodiments[kinds[0]]["file_path"]
        args.update(left_robot_file=robot, right_robot_file=robot, dual_arm_embodied=True)
        args["left_embodiment_config"] = ep.get_embodiment_config(robot)
        args["right_embodiment_config"] = ep.get_embodiment_config(robot)
        return args

    def _solvable(self, index: int) -> dict[str, Any]:
        """The ``index``-th expert-solvable seed, searching (and caching) candidates as needed."""
        cache = self._cache
        while len(cache["solvable"]) <= index:
            if not self.search_seeds:
                raise UsageError(f"the RMBench seed cache {self._cache_path} holds {len(cache['solvable'])} seeds of "
                                 f"{self.task}, episode {index} needs more; run with search_seeds=true")
            seed = int(cache["next_candidate"])
            info = self._expert_solves(len(cache["solvable"]), seed)
            if info is not None:
                cache["solvable"].append({"seed": seed, "info": info})
            cache["next_candidate"] = seed + 1
            write_seed_cache(self._cache_path, cache)
        return cache["solvable"][index]

    def _expert_solves(self, ep_num: int, seed: int) -> dict | None:
        """``eval_policy.eval_policy``'s expert check of one candidate seed."""
        from envs.utils.create_actor import UnStableError

        env = self.env
        with _in_dir(self.root):
            try:
                env.setup_demo(now_ep_num=ep_num, seed=seed, is_test=True, **self.args)
                episode_info = env.play_once()
                env.close_env()
            except UnStableError:
                env.close_env()
                return None
            except Exception:  # noqa: BLE001 - the official loop skips a seed on any expert error
                with contextlib.suppress(Exception):
                    env.close_env()
                return None
            if env.plan_success and env.check_success():
                return json.loads(json.dumps(episode_info.get("info", {}), default=str))
        return None

    def _stages(self) -> tuple[int, int]:
        counter = STAGE_COUNTERS.get(self.task or "")
        if counter is None:
            return 0, 0
        attr, total = counter
        return min(int(getattr(self.env, attr, 0)), total), total

    def _frame(self, obs: dict) -> Frame:
        cams = obs["observation"]
        rgb = {name: np.ascontiguousarray(np.asarray(cams[cam]["rgb"], np.uint8)) for name, cam in CAMERAS.items()}
        return Frame(step=self._step, t=self._step / self.suite.card.control_hz, history_image=rgb["history"],
                     current_images={"left_wrist": rgb["left_wrist"], "right_wrist": rgb["right_wrist"]},
                     proprio=np.asarray(obs["joint_action"]["vector"], np.float32).reshape(-1),
                     privileged={"endpose": dict(obs.get("endpose", {})), "sim_seed": getattr(self, "_seed", None)})


def preflight(spec: SuiteSpec, options: dict[str, Any] | None = None) -> None:
    """Raises when no RMBench task can run here: no checkout (NotInstalled), no CUDA device
    (RenderingUnavailable) or an incomplete simulator stack (NotInstalled). Missing assets are left
    to ``make`` (AssetsMissing, per task)."""
    root = resolve_root({**spec.adapter_options, **(options or {})}.get("root"))
    gpu, pkgs, _assets = problems(root)
    if gpu:
        raise RenderingUnavailable(f"RMBench cannot run on this machine: {'; '.join(gpu + pkgs)}. {INSTALL_HINT}")
    if pkgs:
        raise NotInstalled(f"RMBench's simulator stack is incomplete: {'; '.join(pkgs)}. {INSTALL_HINT}")


# ---- memarena doctor rmbench ----------------------------------------------------------------------

def _check(name: str, ok: bool, found: str, fix: str) -> Check:
    return Check(name, ok, found, "" if ok else fix)


def _cached_seeds(task: str) -> int:
    with contextlib.suppress(OSError, ValueError, AttributeError):
        return len(json.loads(seed_cache_path(task).read_text()).get("solvable", ()))
    return 0


def doctor_checks(spec: SuiteSpec) -> list[Check]:
    """The checkout, CUDA, cuRobo and the pinned sapien/mplib, the assets and the seed caches."""
    own_env = "in RMBench's own environment: pip install -r script/requirements.txt, then bash script/_install.sh"
    try:
        root: Path | None = resolve_root(spec.adapter_options.get("root"))
        checks = [Check(f"RMBench checkout ({ROOT_ENV})", True, str(root))]
    except NotInstalled as exc:
        root = None
        given = spec.adapter_options.get("root") or os.environ.get(ROOT_ENV)
        checks = [Check(f"RMBench checkout ({ROOT_ENV})", False, str(exc).split(";")[0] if given else f"{ROOT_ENV} is not set",
                        INSTALL_HINT)]
    dev = cuda_device()
    checks.append(_check("NVIDIA GPU (CUDA)", dev is not None, dev or "no CUDA device visible to torch",
                         "a machine with an NVIDIA GPU and driver, and torch==2.4.1 with CUDA"))
    has_curobo = importlib.util.find_spec("curobo") is not None
    checks.append(_check("cuRobo (curobo)", has_curobo, "importable" if has_curobo else "not found",
                         "cd <checkout> && bash script/_install.sh (builds NVlabs/curobo v0.7.8 in envs/curobo)"))
    for dist, want in PINS.items():
        got = _version(dist)
        checks.append(_check(f"{dist}=={want}", got == want, got or "not installed", own_env))
    if root is not None:
        missing = [p for p in ASSETS if not (root / p).exists()]
        checks.append(_check("RMBench assets", not missing, "present" if not missing else f"missing {', '.join(missing)}",
                             DOWNLOAD))
    full = sum(_cached_seeds(t.name) >= t.episodes for t in spec.card.tasks)
    checks.append(Check("expert-solvable seed cache (optional)", True,
                        f"{full}/{len(spec.card.tasks)} tasks complete in {seed_cache_path('x').parent}; "
                        "the rest are searched by running the expert"))
    return checks
