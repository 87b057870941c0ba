"""The runner: plan every episode, execute them (in-process, in worker processes or on Ray), one row each.

Every random choice derives from the EpisodeKey, so results never depend on the worker count, the
backend, the shard or the order episodes run in. A crashed episode becomes a row with its
``failure_reason``; a worker process that dies is replaced and its episode retried (``retries``
times, then recorded as an error row saying why); a run killed at any moment resumes with
``--resume`` without duplicating or losing a row. A row that cannot be written (a full disk) stops
the run with :class:`ResultsWriteError`; the rows written before it stay intact.

Execution backends live in :mod:`memarena.backends`, sharding and merging in :mod:`memarena.shards`,
episode videos in :mod:`memarena.video`.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import provenance, results
from .episode import EpisodeKey, Frame, StepResult
from .errors import INFRASTRUCTURE_ERRORS, ConfigMismatch, MemarenaError, NotInstalled, UsageError
from .plan import Plan, make_plan
from .registry import ACTORS, MEMORY, SUITES, load_object, load_plugins
from .suites import SuiteSpec, memory_config_hash, protocol_hash, stable_hash

DEFAULT_OUTPUT = Path("results/runs")


@dataclass(frozen=True)
class RunConfig:
    """Everything that decides a run's rows. Fields after ``adapter_options`` do not change results
    and are left out of the configuration hash."""

    suite: str
    policy: str = "native"
    actor: str | None = None  # None: the suite's default actor
    tasks: tuple[str, ...] | None = None
    episodes: int | None = None
    limit: int | None = None
    intervention: str = "none"
    memory_options: dict[str, Any] = field(default_factory=dict)
    actor_options: dict[str, Any] = field(default_factory=dict)
    adapter_options: dict[str, Any] = field(default_factory=dict)
    # not hashed
    workers: int = 1
    output: Path = DEFAULT_OUTPUT
    run_name: str | None = None
    resume: bool = False
    retry_errors: bool = False
    plugins: tuple[str, ...] = ()
    progress: bool = True
    # execution (not hashed either: they never change a row's outcome)
    backend: str = "local"  # "local" (in-process for 1 worker, else spawned processes) | "ray"
    ray_address: str | None = None  # None: $RAY_ADDRESS if set, else a local Ray started for the run
    ray_runtime_env: dict[str, Any] = field(default_factory=dict)  # over the suite's own runtime_env
    ray_actor_options: dict[str, Any] = field(default_factory=dict)  # e.g. {"num_cpus": 1, "num_gpus": 0.5}
    retries: int = 2  # re-runs of an episode whose worker died, before it becomes an error row
    episode_timeout_s: float | None = None  # wall-clock seconds an episode may run before its worker is killed
    shard_id: int = 0
    num_shards: int = 1
    record_video: str = "none"  # none | failures | all | first:N

    _UNHASHED = ("workers", "output", "run_name", "resume", "retry_errors", "plugins", "progress", "backend",
                 "ray_address", "ray_runtime_env", "ray_actor_options", "retries", "episode_timeout_s", "shard_id",
                 "num_shards", "record_video")

    def identity(self) -> dict[str, Any]:
        """The hashed part. A server's address is where a model runs, not what it is (the model's own
        checkpoint hash is in every row), so ``url`` stays out and a moved server can ``--resume``."""
        ident = {k: v for k, v in dataclasses.asdict(self).items() if k not in self._UNHASHED}
        ident["actor_options"] = {k: v for k, v in self.actor_options.items() if k != "url"}
        return ident


def _construct(factory: Any, kind: str, name: str, options: dict[str, Any], *args: Any) -> Any:
    """Builds a memory or actor; an option it does not take is the user's error, not a traceback."""
    try:
        return factory(*args, **options)
    except TypeError as exc:
        if options and "argument" in str(exc):
            raise UsageError(f"{kind} {name!r} does not accept options {sorted(options)}: {exc}") from exc
        raise


@dataclass
class RunSummary:
    """What a finished (or interrupted) run did, for the CLI's last lines."""

    run_dir: Path
    planned: int
    already_done: int = 0
    ran: int = 0
    successes: int = 0
    counted: int = 0
    errors: int = 0
    infra_errors: int = 0
    interrupted: bool = False
    worker_deaths: int = 0  # worker processes / Ray actors that died mid-episode (each replaced)
    retried: int = 0  # episodes re-run after a worker death
    shard: tuple[int, int] = (0, 1)


class ResultsWriteError(MemarenaError):
    """A row (or the manifest) could not be written, e.g. the results disk is full. The run stops;
    every row written before stays intact and no partial file is left."""

    def __init__(self, run_dir: Path, error: BaseException | str, summary: RunSummary | None = None):
        self.run_dir, self.summary = Path(run_dir), summary
        edir = results.episodes_dir(run_dir)
        written = len(list(edir.glob("*.parquet"))) if edir.is_dir() else 0
        super().__init__(
            f"cannot write results under {run_dir}: {error}. The run stopped; the {written} rows already in "
            f"{edir} are intact and no partial file was left. Free space (or fix permissions), then rerun "
            "the same command with --resume")


@dataclass
class Prepared:
    """A resolved, validated run: what to execute and where rows go."""

    spec: SuiteSpec
    config: RunConfig
    plan: Plan
    run_dir: Path
    config_hash: str
    todo: list[EpisodeKey]
    already_done: int
    keys: tuple[EpisodeKey, ...] = ()  # this shard's planned keys (the whole plan when unsharded)

    def __post_init__(self) -> None:
        if not self.keys:
            self.keys = self.plan.keys

    @property
    def shard(self) -> tuple[int, int]:
        return self.config.shard_id, self.config.num_shards


def resolve_suite(name_or_spec: str | SuiteSpec) -> SuiteSpec:
    return name_or_spec if isinstance(name_or_spec, SuiteSpec) else SUITES.get(name_or_spec)


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "-" for c in text)[:40]


def shard_suffix(shard_id: int, num_shards: int) -> str:
    """The run-directory suffix of a shard ('' when unsharded)."""
    return f"-shard{shard_id}of{num_shards}" if num_shards > 1 else ""


def base_run_name(config: RunConfig, spec: SuiteSpec, config_hash: str) -> str:
    return config.run_name or "-".join(
        [_slug(spec.name), _slug(config.policy), _slug(config.actor)]
        + ([_slug(config.intervention)] if config.intervention != "none" else []) + [config_hash[:8]])


def _check_execution_options(config: RunConfig) -> None:
    if config.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {config.workers}")
    if config.backend not in ("local", "ray"):
        raise UsageError(f"--backend must be 'local' or 'ray', got {config.backend!r}")
    if config.retries < 0:
        raise UsageError(f"--retries must be at least 0, got {config.retries}")
    if config.episode_timeout_s is not None and not config.episode_timeout_s > 0:
        raise UsageError(f"--episode-timeout must be a positive number of seconds, got {config.episode_timeout_s}")
    if config.num_shards < 1 or not 0 <= config.shard_id < config.num_shards:
        raise UsageError(f"--shard-id must lie in [0, --num-shards) and --num-shards be >= 1, got "
                         f"--shard-id {config.shard_id} --num-shards {config.num_shards}")
    from . import video

    if video.parse_mode(config.record_video).enabled:
        video.require_encoder()
    if config.backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError as exc:
            raise NotInstalled(f"--backend ray needs Ray ({exc}). Install it with: pip install 'memarena[ray]'") from exc


def prepare(config: RunConfig, spec: SuiteSpec | None = None) -> Prepared:
    """Resolves names (unknown ones raise with a suggestion), plans keys and checks the run directory.

    With ``num_shards > 1`` the run directory is ``<name>-shard<i>of<n>`` and runs keys
    ``i, i+n, i+2n, ...`` of the plan; its manifest records the whole plan and the shard.
    """
    load_plugins(list(config.plugins))
    spec = spec or resolve_suite(config.suite)
    if config.actor is None:
        config = dataclasses.replace(config, actor=spec.default_actor)
    MEMORY.get(config.policy), ACTORS.get(config.actor)  # fail on unknown names before any work
    defaults = getattr(ACTORS.get(config.actor), "option_defaults", None)
    if callable(defaults):  # options the actor needs for this memory, unless the user set them
        given = defaults(spec, config.policy, dict(config.actor_options))
        config = dataclasses.replace(config, **{
            field_: dict(given.get(field_, {})) | dict(getattr(config, field_))
            for field_ in ("memory_options", "actor_options")})
    if config.intervention != "none":
        from . import interventions

        interventions.parse(config.intervention).check(MEMORY.get(config.policy))
    _construct(MEMORY.get(config.policy), "memory interface", config.policy, config.memory_options)
    _check_execution_options(config)
    plan = make_plan(spec.card, config.tasks, config.episodes, config.limit)
    if not (config.backend == "ray" and config.ray_runtime_env):  # a runtime_env brings its own packages
        from .doctor import preflight

        preflight(spec, spec.adapter_options | config.adapter_options)  # before any row or manifest is written
    identity = config.identity() | {"protocol_hash": protocol_hash(spec.card), "memory_config_hash": memory_config_hash(spec.memory)}
    config_hash = stable_hash(identity)
    base = base_run_name(config, spec, config_hash)
    name = base + shard_suffix(config.shard_id, config.num_shards)
    run_dir = Path(config.output) / name
    keys = plan.keys[config.shard_id::config.num_shards]
    shard = {"id": config.shard_id, "count": config.num_shards, "keys": [k.id for k in keys]}
    manifest = results.read_manifest(run_dir)
    if manifest is not None and manifest.get("config_hash") != config_hash:
        raise ConfigMismatch(
            f"{run_dir} was written by another configuration (hash {manifest.get('config_hash')}, now {config_hash}); "
            "choose another --output or --run-name"
        )
    if manifest is not None and manifest.get("shard", {"id": 0, "count": 1}) | {"keys": shard["keys"]} != shard:
        raise ConfigMismatch(f"{run_dir} holds shard {manifest.get('shard', {}).get('id')} of "
                             f"{manifest.get('shard', {}).get('count')}, not shard {config.shard_id} of {config.num_shards}")
    done = _done_keys(run_dir, config.retry_errors)
    done_here = done & set(shard["keys"])
    if done_here and not config.resume:
        raise UsageError(f"{run_dir} already holds {len(done_here)} of {len(keys)} rows; pass --resume to continue it")
    todo = [k for k in keys if k.id not in done]
    if manifest is None:
        try:
            results.write_manifest(run_dir, {
                "run_id": name, "config_hash": config_hash, "config": json.loads(json.dumps(identity, default=str)),
                "planned": [k.as_dict() for k in plan.keys], "on_protocol": plan.on_protocol, "shard": shard,
                "invocation": _invocation(config, base),
                "created_at": _now(), "harness_version": provenance.harness_version(), "git_sha": provenance.git_state()[0],
            })
        except OSError as exc:
            raise ResultsWriteError(run_dir, exc) from exc
    from . import video

    video.clean_stale(run_dir)
    return Prepared(spec, config, plan, run_dir, config_hash, todo, len(keys) - len(todo), keys=tuple(keys))


def _invocation(config: RunConfig, base_name: str) -> dict[str, Any]:
    """The unhashed options a completion command (``memarena merge``) needs to re-create this run."""
    return {"output": str(config.output), "run_name": config.run_name, "base_name": base_name,
            "plugins": list(config.plugins), "workers": config.workers, "backend": config.backend,
            "ray_address": config.ray_address, "record_video": config.record_video, "retries": config.retries,
            "episode_timeout_s": config.episode_timeout_s}


def _done_keys(run_dir: Path, retry_errors: bool) -> set[str]:
    """Episode ids with a readable row; unreadable files are moved aside so their key runs again."""
    edir = results.episodes_dir(run_dir)
    if not edir.is_dir():
        return set()
    for stale in edir.glob(".*.tmp"):  # left by a writer killed mid-write; never a row
        stale.unlink(missing_ok=True)
    done = set()
    for path in edir.glob("*.parquet"):
        try:
            row = results.read_row_file(path)
        except results.CorruptResult as exc:
            path.rename(path.with_suffix(".parquet.corrupt"))
            print(f"warning: {exc}; moved aside, its episode runs again")
            continue
        if retry_errors and row["status"].iloc[0] != results.STATUS_OK:
            continue
        done.add(path.stem)
    return done


def _now() -> str:
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")


def make_base_row(prepared: Prepared, key: EpisodeKey, checkpoint_sha256: str = "", intervention: str | None = None,
                  git: tuple[str, bool] | None = None) -> results.EpisodeRow:
    """A row with every key, policy, protocol and provenance field filled and the outcome left empty."""
    spec, cfg = prepared.spec, prepared.config
    task = spec.card.task(key.task)
    if intervention is None:
        intervention = "none"
        if cfg.intervention != "none":
            from . import interventions

            intervention = str(interventions.parse(cfg.intervention))
    sha, dirty = git or provenance.git_state()
    return results.EpisodeRow(
        run_id=prepared.run_dir.name, suite=spec.name, task=key.task, category=task.category,
        episode_index=key.episode_index, seed=key.seed, episode_id=key.id, policy=cfg.policy, actor=cfg.actor,
        memory_interface=MEMORY.path(cfg.policy), checkpoint_sha256=checkpoint_sha256,
        intervention=intervention, memory_config_hash=memory_config_hash(spec.memory), protocol_hash=protocol_hash(spec.card),
        protocol_version=spec.card.version, on_protocol=prepared.plan.on_protocol, max_steps=task.max_steps,
        harness_version=provenance.harness_version(), git_sha=sha, git_dirty=dirty,
        packages=provenance.package_versions(), host=provenance.host(), started_at=_now(),
        task_attrs=json.dumps(task.attrs, sort_keys=True, default=str),
    )


class EpisodeWorker:
    """Owns one simulator (created lazily, one task at a time), one memory and one actor.

    ``video_dir`` is where episode videos go (``<run_dir>/videos`` by default; a Ray actor stages
    them locally and ships the bytes to the driver); rows always name them ``videos/<key.id>.mp4``.
    """

    def __init__(self, prepared: Prepared, video_dir: Path | None = None):
        self.p = prepared
        cfg, spec = prepared.config, prepared.spec
        self.memory = _construct(MEMORY.get(cfg.policy), "memory interface", cfg.policy, cfg.memory_options)
        self.actor = _construct(ACTORS.get(cfg.actor), "actor", cfg.actor, cfg.actor_options, spec)
        self.intervention = None
        if cfg.intervention != "none":
            from . import interventions

            self.intervention = interventions.parse(cfg.intervention)
        self.adapter: Any = None
        self.adapter_task: str | None = None
        self.sha, self.dirty = provenance.git_state()
        from . import video

        self.video_mode = video.parse_mode(cfg.record_video)
        self.video_dir = Path(video_dir) if video_dir is not None else Path(prepared.run_dir) / video.VIDEO_DIR
        self._video: Any = None

    @property
    def checkpoint_sha256(self) -> str:
        return getattr(self.actor, "checkpoint_sha256", "")

    def _adapter_for(self, task: str) -> Any:
        if self.adapter is None:
            options = self.p.spec.adapter_options | self.p.config.adapter_options
            self.adapter = load_object(self.p.spec.adapter)(self.p.spec, **options)
        if self.adapter_task != task:
            self.adapter_task = None
            self.adapter.make(task)
            self.adapter_task = task
        return self.adapter

    def _drop_adapter(self) -> None:
        """After a crash the simulator's state is unknown: close it and start afresh next episode."""
        if self.adapter is not None:
            try:
                self.adapter.close()
            except Exception:  # noqa: BLE001 - closing a broken simulator may fail too
                pass
        self.adapter, self.adapter_task = None, None

    def base_row(self, key: EpisodeKey) -> results.EpisodeRow:
        return make_base_row(self.p, key, self.checkpoint_sha256,
                             str(self.intervention) if self.intervention else "none", (self.sha, self.dirty))

    def run(self, key: EpisodeKey) -> results.EpisodeRow:
        row = self.base_row(key)
        t0 = time.perf_counter()
        self._start_video(key)
        try:
            self._episode(key, row)
        except INFRASTRUCTURE_ERRORS as exc:
            row.status, row.success, row.failure_reason = results.STATUS_INFRA, False, f"{type(exc).__name__}: {exc}"
            row.termination_reason = "infra_error"
            self.adapter_task = None  # the task could not be made; try again on the next key
        except Exception as exc:  # noqa: BLE001 - any crash becomes a row; the run goes on
            row.status, row.success, row.failure_reason = results.STATUS_ERROR, False, f"{type(exc).__name__}: {exc}"
            row.termination_reason = "error"
            row.info = json.dumps({"traceback": traceback.format_exc(limit=8)[-4000:]})
            self._drop_adapter()
        finally:
            self._finish_video(key, row)
        row.wall_time_s = time.perf_counter() - t0
        row.finished_at = _now()
        return row

    def _start_video(self, key: EpisodeKey) -> None:
        from . import video

        self._video = None
        if self.video_mode.wants(key):
            self._video = video.EpisodeVideo(self.video_dir / f"{key.id}.mp4", fps=self.p.spec.memory.control_hz)

    def _record(self, frame: Frame) -> None:
        if self._video is not None:
            self._video.add(frame)

    def _finish_video(self, key: EpisodeKey, row: results.EpisodeRow) -> None:
        """Waits for the encoder (it ran alongside the episode) and fills ``video_path``/``video_sha256``."""
        rec, self._video = self._video, None
        if rec is None:
            return
        if row.status == results.STATUS_INFRA or not self.video_mode.keeps(bool(row.success)):
            rec.discard()
            return
        digest = rec.finish()
        if digest is None:
            info = json.loads(row.info or "{}")
            info["video_error"] = rec.error
            row.info = json.dumps(info, sort_keys=True, default=str)
            return
        from . import video

        row.video_path, row.video_sha256 = f"{video.VIDEO_DIR}/{key.id}.mp4", digest

    def _episode(self, key: EpisodeKey, row: results.EpisodeRow) -> None:
        spec = self.p.spec
        adapter = self._adapter_for(key.task)
        memory = self.intervention.wrap(self.memory, key) if self.intervention else self.memory
        mem_view = _viewer(memory)
        act_view = _viewer(self.actor)
        t_env = time.perf_counter()
        frames, instruction = adapter.reset(key)
        env_time = time.perf_counter() - t_env
        memory.reset(instruction, spec.memory)
        self.actor.reset(key, instruction, adapter.action_spec)
        for f in frames:
            memory.write(mem_view(f))
            self._record(f)
        current = frames[-1]
        max_steps, n_exec = row.max_steps, max(1, spec.memory.execute_steps)
        steps, latencies, tokens, peak = 0, [], [], memory.nbytes()
        last: StepResult | None = None
        termination = "max_steps"
        while steps < max_steps and termination == "max_steps":
            context = memory.read(mem_view(current))
            t = time.perf_counter()
            chunk = np.asarray(self.actor.act(context, act_view(current)), dtype=np.float32)
            latencies.append((time.perf_counter() - t) * 1e3)
            tokens.append(int(getattr(context, "token_estimate", 0)))
            chunk = chunk.reshape(1, -1) if chunk.ndim == 1 else chunk
            if chunk.ndim != 2 or len(chunk) == 0:
                raise ValueError(f"actor {self.p.config.actor!r} returned an action chunk of shape {chunk.shape}, expected (n, d_a)")
            for action in chunk[:n_exec]:
                t_env = time.perf_counter()
                last = adapter.step(adapter.action_spec.validate(action))
                env_time += time.perf_counter() - t_env
                steps += 1
                for f in last.frames:
                    memory.write(mem_view(f))
                    self._record(f)
                current = last.frames[-1] if last.frames else current
                row.stages_done = max(row.stages_done, last.stages_done)
                row.stages_total = max(row.stages_total, last.stages_total)
                if last.success and spec.card.success == "once":
                    termination = "success"
                elif last.terminated:
                    termination = "terminated"
                elif last.truncated:
                    termination = "truncated"
                if termination != "max_steps" or steps >= max_steps:
                    break
            peak = max(peak, memory.nbytes())
        row.success = termination == "success" or bool(spec.card.success == "at_end" and last is not None and last.success)
        row.steps, row.termination_reason, row.env_time_s = steps, termination, env_time
        row.decisions = len(latencies)
        if latencies:
            row.decision_latency_ms_p50 = float(np.percentile(latencies, 50))
            row.decision_latency_ms_p95 = float(np.percentile(latencies, 95))
            row.tokens_per_decision_mean, row.tokens_per_decision_max = float(np.mean(tokens)), int(max(tokens))
        row.memory_bytes_peak = int(peak)
        if last is not None and last.info:
            row.info = json.dumps(dict(last.info), sort_keys=True, default=str)
        end = getattr(self.actor, "end_episode", None)  # remote actors report the result to their server
        if callable(end):
            end({"success": row.success, "steps": row.steps, "termination_reason": termination,
                 "stages_done": row.stages_done, "stages_total": row.stages_total})

    def close(self) -> None:
        self._drop_adapter()
        close = getattr(self.actor, "close", None)
        if close:
            close()


def _viewer(consumer: Any) -> Callable[[Frame], Frame]:
    """Privileged state reaches only consumers that declare ``reads_privileged``."""
    if getattr(consumer, "reads_privileged", False):
        return lambda f: f
    return Frame.public


# ---- execution -------------------------------------------------------------------------------


def execute(prepared: Prepared) -> Iterator[tuple[str, bool]]:
    """Runs every key still to do; yields (status, success) as rows are written."""
    from . import backends

    for event in backends.execute(prepared):
        if event.kind == "row":
            yield event.status, event.success


def run(config: RunConfig, spec: SuiteSpec | None = None, on_row: Callable[[RunSummary], None] | None = None,
        prepared: Prepared | None = None) -> RunSummary:
    """Plans and runs ``config``; ``on_row`` is called after every written row (progress display).

    Raises :class:`ResultsWriteError` (with the partial summary as ``.summary``) when a row cannot
    be written; a KeyboardInterrupt ends the run with ``summary.interrupted`` set.
    """
    from . import backends

    prepared = prepared or prepare(config, spec)
    summary = RunSummary(prepared.run_dir, planned=len(prepared.keys), already_done=prepared.already_done,
                         shard=prepared.shard)
    try:
        for event in backends.execute(prepared):
            if event.kind == "died":
                summary.worker_deaths += 1
                summary.retried += bool(event.retrying)
                continue
            summary.ran += 1
            summary.errors += event.status == results.STATUS_ERROR
            summary.infra_errors += event.status == results.STATUS_INFRA
            if event.status != results.STATUS_INFRA:
                summary.counted += 1
                summary.successes += bool(event.success)
            if on_row:
                on_row(summary)
    except KeyboardInterrupt:
        summary.interrupted = True
    except ResultsWriteError as exc:
        exc.summary = summary
        raise
    return summary
