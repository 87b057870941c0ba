"""Per-decision latency of a remote actor (``memarena serve`` in another process, loopback) against the
same actor in-process, side by side, for payloads from tiny to a 60-frame video context.

    .venv/bin/python bench/remote_overhead.py [--n 300] [--frames 60] [--size 128]

Each case times ``actor.act(context, frame)`` exactly as the runner does (``time.perf_counter`` around
the call): in-process that is the actor alone; remote it is encode + send + server decode + actor +
encode + receive + decode. The served actor is the toy suite's oracle (``tests/toy.py``), so the
model's own cost is ~0 and the ratio is pure transport overhead.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from memarena.policies.actors.remote import RemoteActor  # noqa: E402
from toy import SUITE, CueOracle, ToyAdapter  # noqa: E402

from memarena.episode import Frame  # noqa: E402
from memarena.memory import VideoContext  # noqa: E402
from memarena.remote import wire  # noqa: E402


def cases(frames: int, size: int) -> list[tuple[str, VideoContext, Frame]]:
    rng = np.random.default_rng(0)

    def img(h, w):
        return rng.integers(0, 255, (h, w, 3), np.uint8)

    out = []
    f = Frame(0, 0.0, img(4, 4), {"wrist": img(4, 4)}, np.zeros(1, np.float32), {"cue": 2})
    out.append(("toy oracle, 1 frame 4x4", VideoContext(frames=f.history_image[None], steps=np.zeros(1, np.int64),
                                                        timestamps_s=np.zeros(1)), f))
    f = Frame(0, 0.0, img(size, size), {"wrist": img(size, size)}, np.zeros(7, np.float32), {"cue": 2})
    out.append((f"current frame, 2 cams {size}x{size}", VideoContext(
        current=dict(f.current_images), proprio=f.proprio, frames=f.history_image[None], steps=np.zeros(1, np.int64),
        timestamps_s=np.zeros(1)), f))
    video = rng.integers(0, 255, (frames, size, size, 3), np.uint8)
    out.append((f"video context {frames}x{size}x{size}x3", VideoContext(
        current=dict(f.current_images), proprio=f.proprio, frames=video, steps=np.arange(frames, dtype=np.int64),
        timestamps_s=np.arange(frames) / 10.0), f))
    return out


def time_calls(actor, ctx, frame, n: int, warmup: int) -> np.ndarray:
    for _ in range(warmup):
        actor.act(ctx, frame)
    out = np.empty(n)
    for i in range(n):
        t = time.perf_counter()
        actor.act(ctx, frame)
        out[i] = (time.perf_counter() - t) * 1e3
    return out


def start_server() -> tuple[subprocess.Popen, str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "tests"), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-m", "memarena", "serve", "--actor", "toy-oracle", "--suite", "toy",
                             "--port", "0", "--plugin", "toy"], stderr=subprocess.PIPE, text=True, env=env)
    for line in proc.stderr:
        m = re.search(r"listening on (ws://\S+)", line)
        if m:
            return proc, m.group(1)
    raise SystemExit(f"server did not start (exit code {proc.wait()})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300, help="timed calls per case (the video case uses n/3)")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--size", type=int, default=128)
    args = ap.parse_args()
    proc, url = start_server()
    try:
        key = SUITE.card.key("cue", 0)
        local = CueOracle(SUITE)
        remote = RemoteActor(SUITE, url=url)
        for a in (local, remote):
            a.reset(key, "choose the colour you saw", ToyAdapter.action_spec)
        print(f"memarena remote overhead  (protocol {wire.PROTOCOL}/{wire.PROTOCOL_VERSION}, loopback, server pid {proc.pid})")
        print(f"{'case':36} {'payload':>10} {'in-proc p50':>12} {'remote p50':>11} {'remote p95':>11} "
              f"{'server p50':>11} {'ratio p50':>10} {'overhead':>10}")
        for name, ctx, frame in cases(args.frames, args.size):
            n = args.n if ctx.frames.shape[0] < 10 else max(20, args.n // 3)
            payload = len(wire.pack({"type": "observation", "v": 1, "seq": 1, "context": ctx, "frame": frame}))
            lt = time_calls(local, ctx, frame, n, warmup=10)
            remote.server_infer_ms.clear()
            rt = time_calls(remote, ctx, frame, n, warmup=10)
            server = np.percentile(remote.server_infer_ms[-n:], 50)
            l50, r50, r95 = np.percentile(lt, 50), np.percentile(rt, 50), np.percentile(rt, 95)
            print(f"{name:36} {payload / 1e6:>8.3f}MB {l50:>10.4f}ms {r50:>9.3f}ms {r95:>9.3f}ms {server:>9.4f}ms "
                  f"{r50 / l50:>9.0f}x {r50 - l50:>8.3f}ms")
        rt_stats = remote.stats()["round_trip"]
        print(f"client-side round trips over the run: {rt_stats['calls']} calls, p50 {rt_stats['p50_ms']:.3f} ms, "
              f"p95 {rt_stats['p95_ms']:.3f} ms")
        remote.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)


if __name__ == "__main__":
    main()
