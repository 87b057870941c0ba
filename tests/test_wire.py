"""The wire codecs: round trips of every context type, and refusal of everything unsafe."""

from __future__ import annotations

import dataclasses
import os
import pickle

import msgpack
import numpy as np
import pytest

from memarena.episode import Frame
from memarena.memory import (
    FramesContext,
    FrameSetContext,
    MemoryContext,
    StateContext,
    SymbolicContext,
    TokenContext,
    VideoContext,
)
from memarena.remote import wire


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape \
            and np.array_equal(a, b)
    if isinstance(a, Frame):
        return type(b) is Frame and all(_same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


def _frame(step=3, privileged=None):
    img = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    return Frame(step, step / 20, img, {"wrist": img[::-1].copy()}, np.linspace(0, 1, 7, dtype=np.float32),
                 privileged or {})


@pytest.mark.parametrize("value", [
    np.zeros((2, 3), np.float32), np.arange(6, dtype=np.int64), np.array([True, False]), np.zeros((0, 4, 4, 3), np.uint8),
    np.arange(3, dtype=">f8"), np.array(["a", "bc"]), np.float32(1.5), np.int64(-3), np.bool_(True),
    (1, "a", None, b"raw"), [1.5, [2, (3,)]], {"nested": {"x": np.ones(2, np.float16)}},
])
def test_values_round_trip_with_their_types(value):
    assert _same(wire.unpack(wire.pack(value)), value)


def test_non_contiguous_arrays_round_trip():
    a = np.arange(24, dtype=np.float32).reshape(4, 6)[:, ::2]
    assert _same(wire.unpack(wire.pack(a)), np.ascontiguousarray(a))


def test_decoded_arrays_are_writable_copies():
    out = wire.unpack(wire.pack(np.zeros(3, np.float32)))
    out[0] = 1.0


@pytest.mark.parametrize("ctx", [
    MemoryContext(instruction="go"),
    VideoContext(current={"wrist": np.ones((4, 4, 3), np.uint8)}, proprio=np.ones(7, np.float32), instruction="pick",
                 token_estimate=12, frames=np.ones((3, 4, 4, 3), np.uint8), steps=np.array([0, 5, 10]),
                 timestamps_s=np.array([0.0, 0.25, 0.5]), timestamp_mode="absolute"),
    FrameSetContext(frames=np.zeros((8, 2, 2, 3), np.uint8), ordered=True),
    TokenContext(tokens=np.random.default_rng(0).normal(size=(64, 16)).astype(np.float32)),
    StateContext(state=np.ones((16, 8), np.float32)),
    SymbolicContext(objects=({"name": "cup", "color": "red", "pos": np.zeros(3)},),
                    events=({"t": 1.5, "what": "covered", "objects": ("cup", "ball")},)),
    FramesContext(frames=(_frame(1), _frame(2, {"cue": 3, "pose": np.ones(7)}))),
])
def test_every_context_type_is_rebuilt_into_its_own_class(ctx):
    out = wire.unpack(wire.pack({"context": ctx}))["context"]
    assert type(out) is type(ctx)
    for f in dataclasses.fields(ctx):
        assert _same(getattr(out, f.name), getattr(ctx, f.name)), f.name


def test_torch_tokens_come_back_as_tensors():
    torch = pytest.importorskip("torch")
    ctx = TokenContext(tokens=torch.arange(12, dtype=torch.float32).reshape(3, 4))
    out = wire.unpack(wire.pack(ctx))
    assert isinstance(out.tokens, torch.Tensor) and torch.equal(out.tokens, ctx.tokens)


def test_frames_round_trip_with_privileged_state():
    f = _frame(privileged={"cue": 2, "actors": {"cup": np.ones(7)}, "env_id": "X"})
    assert _same(wire.unpack(wire.pack(f)), f)


@pytest.mark.parametrize("bad", [np.array([object()]), np.zeros(2, np.complex64), np.zeros(2, dtype=[("a", "<i4")]),
                                 np.zeros(2, dtype="V4"), {1: "int key"}, {1.5: "float key"}, object(), {1, 2}])
def test_unsafe_values_are_refused_when_encoding(bad):
    with pytest.raises(wire.WireError):
        wire.pack(bad)


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _nd(dtype, shape, data):
    return msgpack.packb({"x": {"__nd__": True, "dtype": dtype, "shape": shape, "data": data}}, use_bin_type=True)


def test_unsafe_messages_are_refused_and_pickle_is_never_loaded(tmp_path):
    marker = tmp_path / "pwned"
    evil = pickle.dumps(_Evil(marker))
    bad_messages = [
        evil,                                                                  # a raw pickle
        msgpack.packb({"x": msgpack.ExtType(1, evil)}, use_bin_type=True),     # pickle in an extension type
        msgpack.packb(msgpack.Timestamp(1, 0)),                                # the built-in timestamp extension
        _nd("|O", [1], evil[:8]),                                              # object dtype carrying pickle bytes
        _nd("<c8", [1], b"\0" * 8),                                            # complex
        _nd("|V4", [1], b"\0" * 4),                                            # void
        _nd("[('a', 'O')]", [1], b"\0" * 8),                                   # structured with objects
        _nd("<f4", [2], b"\0" * 4),                                            # data shorter than dtype x shape
        _nd("<f4", [-1], b""),                                                 # negative shape
        _nd("<f4", "2", b"\0" * 8),                                            # shape not a list
        _nd(7, [1], b"\0" * 4),                                                # dtype not a string
        msgpack.packb({1: "x"}),                                               # int map key (strict_map_key)
        msgpack.packb({"__context__": "no-such-kind", "fields": {}}),
        msgpack.packb({"__context__": "video", "fields": {"no_such_field": 1}}),
        msgpack.packb({"__frame__": {"step": 0, "t": 0.0, "history_image": None, "evil": 1}}),
        msgpack.packb({"__tuple__": "notalist"}),
        b"\xc1",                                                               # never-used msgpack byte
        b"\x92\x01",                                                           # truncated array
        b"\x91" * 5000 + b"\x01",                                              # very deep nesting
    ]
    for data in bad_messages:
        with pytest.raises(wire.WireError):
            wire.unpack(data)
    with pytest.raises(wire.WireError):
        wire.unpack("a text frame")
    with pytest.raises(wire.WireError, match="exceeds"):
        wire.unpack(b"\xc4\x10" + b"\0" * 16, max_bytes=8)
    assert not marker.exists()


# -- openpi: the actor's codec is openpi_client.msgpack_numpy itself, decoding bounded and checked ---

openpi_client = pytest.importorskip("openpi_client", reason="the openpi extra (pip install 'memarena[openpi]')")
from memarena.policies.actors import openpi as openpi_actor  # noqa: E402
from openpi_client import msgpack_numpy  # noqa: E402


def test_openpi_messages_are_openpi_clients_own_bytes():
    obs = {"observation/image": np.arange(48, dtype=np.uint8).reshape(4, 4, 3),
           "observation/state": np.linspace(0, 1, 8, dtype=np.float32), "prompt": "pick up the cup",
           "scalar": np.float32(0.5), "nested": {"a": [np.int64(2), 3]}}
    assert openpi_actor.encode(obs) == msgpack_numpy.packb(obs)
    back = openpi_actor.decode(msgpack_numpy.packb(obs))
    assert _same(back["observation/image"], obs["observation/image"]) and back["prompt"] == obs["prompt"]
    assert type(back["scalar"]) is np.float32 and back["nested"]["a"][1] == 3
    reply = {"actions": np.ones((10, 7), np.float32), "server_timing": {"infer_ms": 1.5}}
    assert _same(msgpack_numpy.unpackb(openpi_actor.encode(reply))["actions"], reply["actions"])


def test_openpi_codec_refuses_unsafe_payloads():
    with pytest.raises(wire.WireError):
        openpi_actor.encode({"x": np.zeros(1, np.complex128)})
    for bad in [msgpack.packb({b"__ndarray__": True, b"data": b"\0" * 8, b"dtype": "|O", b"shape": (1,)}),
                msgpack.packb({b"__ndarray__": True, b"data": b"\0" * 3, b"dtype": "<f4", b"shape": (1,)}),
                msgpack.packb({"x": msgpack.ExtType(3, b"x")}), msgpack.packb([msgpack.Timestamp(1, 0)]),
                msgpack.packb([[{} for _ in range(1000)] for _ in range(200)]),
                pickle.dumps({"a": 1})]:
        with pytest.raises(wire.WireError):
            openpi_actor.decode(bad)
