"""``memarena collect`` / ``train`` / ``probe``: the reference memory reader (docs/reference.md)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from memarena.checkpoints import checkpoint_dir, shipped_training_sets, training_set
from memarena.cli.app import app, out
from memarena.cli.options import PluginOpt, parse_pairs
from memarena.registry import load_plugins


def _tasks(tasks: Optional[str]) -> list[str] | None:
    return [t.strip() for t in tasks.split(",") if t.strip()] if tasks else None


@app.command()
def collect(
    suite: str = typer.Option("mikasa", "--suite", "-s", help="Suite to record from."),
    tasks: Optional[str] = typer.Option(None, "--tasks", help="Comma-separated tasks (default: those with a memory query)."),
    episodes: int = typer.Option(20, "--episodes", help="Episodes per task."),
    output: Path = typer.Option(..., "--output", "-o", help="Directory for the .npz episodes (resumable)."),
    seed_start: Optional[int] = typer.Option(None, "--seed-start", help="First seed (default 10000 train; use 20000 for probe sets)."),
    motion: Optional[str] = typer.Option(None, "--motion", help="Mix as NAME=P,... of oracle, noisy, random (default oracle=0.5,noisy=0.3,random=0.2)."),
    compact: bool = typer.Option(False, "--compact", help="Store each episode's compact copy (history at the reader's 64x64 input, "
                                                         "no current camera: ~2% of the size; trains and probes identically)."),
    cover: int = typer.Option(0, "--cover", help="Then record further seeds (read at reset, in order) until every answer "
                                                   "of the task's memory query is shown by at least N episodes."),
    plugin: list[str] = PluginOpt,
) -> None:
    """Record episodes (frames, proprio, privileged latents) with oracle and perturbed motion."""
    load_plugins(plugin)
    import torch

    from memarena.reference.collect import TRAIN_SEED_START, parse_motion
    from memarena.reference.collect import collect as run_collect

    torch.set_num_threads(1)
    mix = parse_motion(motion) if motion else None
    files = run_collect(suite, _tasks(tasks), episodes, output, seed_start if seed_start is not None else TRAIN_SEED_START,
                        mix, log=lambda m: out.print(m, markup=False, highlight=False), compact=compact, cover=cover)
    out.print(f"{len(files)} episodes in {output}")


@app.command()
def train(
    memory: str = typer.Option(..., "--memory", "-m", help="Memory interface the reader reads through."),
    data: Optional[list[Path]] = typer.Option(None, "--data", help="Directory (or files) of recorded episodes; repeatable "
                                                                 "(default: the suite's shipped training set, "
                                                                 "memarena/checkpoints/train/SUITE/; shipped for: "
                                                                 f"{', '.join(shipped_training_sets()) or 'no suite'})."),
    output: Path = typer.Option(..., "--output", "-o", help="Checkpoint file to write."),
    suite: str = typer.Option("mikasa", "--suite", "-s"),
    tasks: Optional[str] = typer.Option(None, "--tasks", help="Comma-separated tasks (default: all recorded)."),
    steps: int = typer.Option(300, "--steps", help="Optimiser steps (the same for every interface)."),
    seed: int = typer.Option(0, "--seed"),
    lr: float = typer.Option(5e-3, "--lr"),
    episodes_per_step: int = typer.Option(8, "--episodes-per-step"),
    decisions_per_episode: int = typer.Option(8, "--decisions-per-episode"),
    memory_option: list[str] = typer.Option([], "--memory-option", help="KEY=VALUE for the memory interface."),
    reader_option: list[str] = typer.Option([], "--reader-option",
                                            help="KEY=VALUE for the reader (dim, layers, heads, readout=cls|positions)."),
    resume: bool = typer.Option(True, "--resume/--no-resume",
                                help="Go on from the state a killed training of the same data and options saved."),
    plugin: list[str] = PluginOpt,
) -> None:
    """Train the reference reader (and the interface's learned parts) on recorded episodes, on a CPU.

    The training state is saved every 25 steps beside the output, so a killed training goes on
    where it stopped when run again and writes the checkpoint an uninterrupted one writes."""
    from memarena.errors import UsageError
    from memarena.reference.train import TrainConfig, check_train_args
    from memarena.reference.train import train as run_train

    load_plugins(plugin)
    config = TrainConfig(steps=steps, seed=seed, lr=lr, episodes_per_step=episodes_per_step,
                         decisions_per_episode=decisions_per_episode)
    check_train_args(memory, output, config)  # before the data are looked for
    if not data:
        if suite not in shipped_training_sets():
            raise UsageError(f"no shipped training set for suite {suite!r} (shipped for: "
                             f"{', '.join(shipped_training_sets()) or 'no suite'}); record one with "
                             f"`memarena collect --suite {suite} --compact --output DIR` and pass --data DIR")
        data = [training_set(suite)]
    meta = run_train(memory, data if len(data) > 1 else data[0], output, suite=suite, tasks=_tasks(tasks),
                     config=config, memory_options=parse_pairs(memory_option) or None,
                     log=lambda m: out.print(m, markup=False, highlight=False), resume=resume,
                     reader_options=parse_pairs(reader_option) or None)
    out.print(f"config hash {meta['config_hash']}, data hash {meta['data_hash']}")


@app.command()
def probe(
    suite: str = typer.Option("mikasa", "--suite", "-s"),
    memory: str = typer.Option(..., "--memory", "-m"),
    data: Optional[Path] = typer.Option(None, "--data", help="Held-out episodes (default: the shipped probe set)."),
    checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", help="Default: the shipped checkpoint."),
    intervene: Optional[str] = typer.Option(None, "--intervene", help="e.g. mask:cue, mask:delay, mask:0-0.2s, current-only."),
    tasks: Optional[str] = typer.Option(None, "--tasks"),
    memory_option: list[str] = typer.Option([], "--memory-option",
                                            help="KEY=VALUE for the memory interface, over the options the reader "
                                                 "was trained with (the default)."),
    as_json: bool = typer.Option(False, "--json"),
    plugin: list[str] = PluginOpt,
) -> None:
    """Latent accuracy of a reader through a memory interface on held-out recorded episodes."""
    from memarena.reference.probe import probe as run_probe

    load_plugins(plugin)
    result = run_probe(suite, memory, data or checkpoint_dir() / "probe" / suite, checkpoint, intervene, _tasks(tasks),
                       parse_pairs(memory_option) or None)
    if as_json:
        out.print_json(json.dumps(result))
        return
    for r in result["rows"]:
        extra = f", rmse {r['rmse']:.3f}" if r["rmse"] == r["rmse"] else ""
        out.print(f"{r['task']}: {memory} [{r['intervention']}] accuracy {r['accuracy']:.3f} "
                  f"(chance {r['chance']:.3f}{extra}; {r['n_episodes']} episodes, {r['n_reads']} reads)",
                  markup=False, highlight=False)
