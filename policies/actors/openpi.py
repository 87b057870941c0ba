"""The ``openpi`` actor: a client of openpi's policy server (``scripts/serve_policy.py``).

Wire format, as ``openpi_client.websocket_client_policy`` speaks it: on connect the server sends one
msgpack message with its metadata; then each ``infer`` is one binary msgpack message (an observation
dict) answered by one message ``{"actions": (H, d_a) array, "server_timing": {...}, ...}``, arrays
encoded by ``openpi_client.msgpack_numpy`` (``{b"__ndarray__": True, b"data", b"dtype", b"shape"}``). A
*text* reply carries a server-side traceback (the server then closes the connection).

``memarena run --suite libero --policy current --actor openpi --url ws://HOST:8000``

Options (``--actor-option KEY=VALUE``):

- ``obs_map``: openpi key -> memarena source. Sources: ``history_image``, ``current.<camera>``,
  ``proprio``, ``instruction``, ``step``, ``t``, ``context.<field>`` (a field of the memory context,
  e.g. ``context.frames`` for a native video). Default::

      {"observation/image": "history_image", "observation/wrist_image": "current.<first C_cur camera>",
       "observation/state": "proprio", "prompt": "instruction"}

  (the keys of openpi's LIBERO example, ``docs/remote_inference.md``).
- ``image_size``: resize every image source with padding to this size (int or [h, w]) on the client,
  as openpi's examples do with ``image_tools.resize_with_pad`` (bilinear here, no antialiasing);
  default: send images as recorded (openpi's input transforms resize on the server).
- ``trim_actions``: keep the first ``d_a`` columns when the server returns wider actions (models
  trained with padded action dims); default False (a width mismatch is an error).
- ``api_key`` (sent as ``Authorization: Api-Key ...``), ``timeout_s`` (60), ``connect_timeout_s``
  (10), ``max_message_bytes`` (64 MiB).

openpi's protocol has no episode boundaries, so ``reset`` sends nothing (it reconnects if the
previous episode lost the connection); a stateful openpi policy cannot tell episodes apart.
Failures raise :class:`~memarena.errors.RemoteError` (the episode's ``failure_reason``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
from memarena.policies.actors.remote import WebSocketLink, _ws_url, round_trip_stats

from memarena.actor import ActorBase
from memarena.episode import ActionSpec, EpisodeKey, Frame
from memarena.errors import RemoteError, UsageError
from memarena.memory import MemoryContext
from memarena.remote import wire
from memarena.suites import SuiteSpec

SIMPLE_SOURCES = ("history_image", "proprio", "instruction", "step", "t")
IMAGE_SOURCES = ("history_image",)


def default_obs_map(suite: SuiteSpec) -> dict[str, str]:
    obs = {"observation/image": "history_image"}
    if suite.memory.current_cameras:
        obs["observation/wrist_image"] = f"current.{suite.memory.current_cameras[0]}"
    obs["observation/state"] = "proprio"
    obs["prompt"] = "instruction"
    return obs


def resize_with_pad(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """Bilinear resize keeping the aspect ratio, zero-padded to (height, width); works on (..., h, w, c)."""
    h, w = image.shape[-3], image.shape[-2]
    if (h, w) == (height, width):
        return image
    ratio = max(h / height, w / width)
    rh, rw = max(1, int(h / ratio)), max(1, int(w / ratio))
    ys = np.clip((np.arange(rh) + 0.5) * h / rh - 0.5, 0, h - 1)
    xs = np.clip((np.arange(rw) + 0.5) * w / rw - 0.5, 0, w - 1)
    y0, x0 = np.floor(ys).astype(int), np.floor(xs).astype(int)
    y1, x1 = np.minimum(y0 + 1, h - 1), np.minimum(x0 + 1, w - 1)
    wy, wx = (ys - y0)[:, None, None], (xs - x0)[None, :, None]
    img = image.astype(np.float32)
    top = img[..., y0, :, :][..., :, x0, :] * (1 - wx) + img[..., y0, :, :][..., :, x1, :] * wx
    bot = img[..., y1, :, :][..., :, x0, :] * (1 - wx) + img[..., y1, :, :][..., :, x1, :] * wx
    out_small = top * (1 - wy) + bot * wy
    if np.issubdtype(image.dtype, np.integer):
        out_small = np.clip(np.rint(out_small), np.iinfo(image.dtype).min, np.iinfo(image.dtype).max)
    out = np.zeros(image.shape[:-3] + (height, width, image.shape[-1]), image.dtype)
    top_pad, left_pad = (height - rh) // 2, (width - rw) // 2
    out[..., top_pad:top_pad + rh, left_pad:left_pad + rw, :] = out_small.astype(image.dtype)
    return out


class OpenPIActor(ActorBase):
    """Client of an openpi ``WebsocketPolicyServer``; see the module docstring."""

    name = "openpi"

    def __init__(self, suite: SuiteSpec, url: str = "", obs_map: Mapping[str, str] | None = None,
                 image_size: int | list[int] | None = None, trim_actions: bool = False, api_key: str | None = None,
                 timeout_s: float = 60.0, connect_timeout_s: float = 10.0,
                 max_message_bytes: int = wire.DEFAULT_MAX_MESSAGE_BYTES, **options: Any):
        if options:
            raise UsageError(f"openpi actor: unknown options {sorted(options)}; known: url, obs_map, image_size, "
                             "trim_actions, api_key, timeout_s, connect_timeout_s, max_message_bytes")
        super().__init__(suite, url=url)
        self.url = _ws_url(url)
        self.obs_map = dict(obs_map) if obs_map is not None else default_obs_map(suite)
        self._check_obs_map()
        if image_size is None:
            self.image_size = None
        elif isinstance(image_size, int):
            self.image_size = (image_size, image_size)
        elif isinstance(image_size, (list, tuple)) and len(image_size) == 2:
            self.image_size = (int(image_size[0]), int(image_size[1]))
        else:
            raise UsageError(f"openpi actor: image_size must be an int or [height, width], got {image_size!r}")
        self.trim_actions, self.timeout_s = bool(trim_actions), float(timeout_s)
        self.api_key = api_key
        self.link = WebSocketLink(self.url, int(max_message_bytes), float(connect_timeout_s), "openpi policy server")
        self.metadata: dict[str, Any] = {}
        self.round_trips_ms: list[float] = []
        self.server_infer_ms: list[float] = []
        self._connect()

    def _check_obs_map(self) -> None:
        if not self.obs_map:
            raise UsageError("openpi actor: obs_map is empty")
        for key, src in self.obs_map.items():
            if not isinstance(key, str) or not isinstance(src, str):
                raise UsageError(f"openpi actor: obs_map entries must be strings, got {key!r}: {src!r}")
            if src in SIMPLE_SOURCES or src.startswith("context.") and len(src) > 8:
                continue
            if src.startswith("current."):
                cam = src.split(".", 1)[1]
                if cam not in self.suite.memory.current_cameras:
                    raise UsageError(f"openpi actor: obs_map[{key!r}] = {src!r}, but suite {self.suite.name!r} has "
                                     f"current cameras {list(self.suite.memory.current_cameras)}")
                continue
            raise UsageError(f"openpi actor: obs_map[{key!r}] = {src!r} is not a source; use one of "
                             f"{list(SIMPLE_SOURCES)}, current.<camera>, context.<field>")

    def _connect(self) -> None:
        self.link.connect_headers = {"Authorization": f"Api-Key {self.api_key}"} if self.api_key else None
        self.link.connect()
        raw = self.link.recv(max(self.link.connect_timeout_s, self.timeout_s), "the server's metadata")
        if isinstance(raw, str):
            self.link.close()
            raise RemoteError(f"openpi policy server at {self.url} sent text instead of metadata: {raw[:500]}")
        try:
            meta = wire.openpi_unpack(raw, self.link.max_message_bytes)
        except wire.WireError as exc:
            self.link.close()
            raise RemoteError(f"openpi policy server at {self.url}: unreadable metadata: {exc}") from exc
        if isinstance(meta, dict) and meta.get("type") == "hello" and meta.get("protocol") == wire.PROTOCOL:
            self.link.close()
            raise RemoteError(f"{self.url} is a memarena policy server; use --actor remote")
        self.metadata = meta if isinstance(meta, dict) else {"metadata": meta}
        self.model = str(self.metadata.get("name", "") or self.metadata.get("policy", "") or "")

    def reset(self, key: EpisodeKey, instruction: str, action_spec: ActionSpec) -> None:
        super().reset(key, instruction, action_spec)
        if not self.link.connected:
            self._connect()

    def _source(self, src: str, context: MemoryContext, frame: Frame) -> Any:
        if src == "history_image":
            value = frame.history_image
        elif src.startswith("current."):
            cam = src.split(".", 1)[1]
            images = frame.current_images or context.current
            if cam not in images:
                raise RemoteError(f"openpi actor: camera {cam!r} is not in this frame (has {sorted(images)})")
            value = images[cam]
        elif src == "proprio":
            value = np.asarray(frame.proprio)
        elif src == "instruction":
            return self.instruction
        elif src == "step":
            return int(frame.step)
        elif src == "t":
            return float(frame.t)
        else:
            name = src.split(".", 1)[1]
            if not any(f.name == name for f in dataclasses.fields(context)):
                raise RemoteError(f"openpi actor: the memory's {type(context).__name__} has no field {name!r}")
            value = getattr(context, name)
            if hasattr(value, "detach"):
                value = value.detach().cpu().numpy()
        if self.image_size and isinstance(value, np.ndarray) and value.ndim >= 3 and value.shape[-1] == 3 \
                and (src in IMAGE_SOURCES or src.startswith("current.") or src == "context.frames"):
            value = resize_with_pad(value, *self.image_size)
        return value

    def observation(self, context: MemoryContext, frame: Frame) -> dict[str, Any]:
        """The dict sent to the openpi server for one decision."""
        return {key: self._source(src, context, frame) for key, src in self.obs_map.items()}

    def act(self, context: MemoryContext, frame: Frame) -> np.ndarray:
        obs = self.observation(context, frame)
        t = time.perf_counter()
        try:
            data = wire.openpi_pack(obs)
        except wire.WireError as exc:
            raise RemoteError(f"cannot encode the openpi observation: {exc}") from exc
        self.link.send(data)
        raw = self.link.recv(self.timeout_s, "an action")
        if isinstance(raw, str):
            self.link.close()
            raise RemoteError(f"error in the openpi policy server:\n{raw[-4000:]}")
        try:
            reply = wire.openpi_unpack(raw, self.link.max_message_bytes)
        except wire.WireError as exc:
            self.link.close()
            raise RemoteError(f"malformed reply from the openpi policy server: {exc}") from exc
        self.round_trips_ms.append((time.perf_counter() - t) * 1e3)
        if not isinstance(reply, dict) or "actions" not in reply:
            raise RemoteError(f"the openpi reply has no 'actions' (keys: {sorted(reply) if isinstance(reply, dict) else type(reply).__name__})")
        timing = reply.get("server_timing")
        if isinstance(timing, dict) and isinstance(timing.get("infer_ms"), (int, float)):
            self.server_infer_ms.append(float(timing["infer_ms"]))
        actions = np.asarray(reply["actions"])
        if actions.dtype.kind not in "fiub":
            raise RemoteError(f"openpi actions have dtype {actions.dtype}")
        actions = actions.reshape(1, -1) if actions.ndim == 1 else actions
        d = self.action_spec.dim
        if actions.ndim != 2 or len(actions) == 0:
            raise RemoteError(f"openpi actions have shape {actions.shape}, expected (H, {d})")
        if actions.shape[1] != d:
            if not (self.trim_actions and actions.shape[1] > d):
                raise RemoteError(f"openpi actions have width {actions.shape[1]}, the adapter's {self.action_spec.control_mode} "
                                  f"needs {d}" + (" (pass --actor-option trim_actions=true to keep the first columns)"
                                                  if actions.shape[1] > d else ""))
            actions = actions[:, :d]
        return actions.astype(np.float32)

    def stats(self) -> dict[str, Any]:
        return {"round_trip": round_trip_stats(self.round_trips_ms), "server_infer": round_trip_stats(self.server_infer_ms)}

    def close(self) -> None:
        self.link.close()
