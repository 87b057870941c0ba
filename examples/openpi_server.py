"""A policy server that speaks openpi's protocol, for trying ``--actor openpi`` without a GPU.

openpi's own wire format (``openpi_client.msgpack_numpy``) over a WebSocket, as openpi's
``scripts/serve_policy.py`` speaks it: metadata on connect, then one observation in, one
``{"actions": (H, d_a), "server_timing": {...}}`` out. Its "model" answers zero actions; put yours
in :func:`infer`.

    python examples/openpi_server.py --port 8000 --name my-model --action-dim 7
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from openpi_client import msgpack_numpy
from websockets.exceptions import ConnectionClosed
from websockets.sync.server import serve


def infer(obs: dict, horizon: int, action_dim: int) -> np.ndarray:
    """Your model here. ``obs`` holds what the run's ``obs_map`` sends: ``observation/image`` (H, W, 3)
    uint8, ``observation/state``, ``prompt``, and with a memory other than ``current`` its context,
    e.g. ``observation/history`` (T, H, W, 3) with ``observation/history_timestamps`` (T,) seconds."""
    return np.zeros((horizon, action_dim), np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--port", type=int, default=8000)
    parser.add_argument("--name", default="zero-policy", help="the model name sent in the metadata")
    parser.add_argument("--action-dim", type=int, default=7)
    parser.add_argument("--horizon", type=int, default=16)
    args = parser.parse_args()

    def handler(ws) -> None:
        ws.send(msgpack_numpy.packb({"name": args.name, "action_horizon": args.horizon}))
        while True:
            try:
                obs = msgpack_numpy.unpackb(ws.recv())
            except ConnectionClosed:
                return
            t = time.perf_counter()
            actions = infer(obs, args.horizon, args.action_dim)
            ws.send(msgpack_numpy.packb({"actions": actions, "server_timing": {"infer_ms": (time.perf_counter() - t) * 1e3}}))

    with serve(handler, "127.0.0.1", args.port, compression=None, max_size=None) as server:
        print(f"listening on ws://127.0.0.1:{args.port} serving {args.name!r}", file=sys.stderr, flush=True)
        server.serve_forever()


if __name__ == "__main__":
    main()
