"""The wire without a server: what goes as JSON or msgpack, exact float32 both ways, stream decoding."""

from __future__ import annotations

import json

import httpx
import numpy as np
import pytest
from bfm_client import Client, codec
from bfm_client.calls import act, rollout_item
from bfm_client.protocol import MSGPACK_MIN_VALUES, StreamDecoder, request_parts


def test_small_bodies_go_as_json_and_big_ones_as_msgpack():
    small = request_parts(act(np.zeros(67), np.zeros(16)), "auto", 5.0)
    assert small["headers"]["Content-Type"] == codec.JSON and small["headers"]["Accept"] == codec.JSON
    big = request_parts(act(np.zeros((MSGPACK_MIN_VALUES, 67)), np.zeros(16)), "auto", 5.0)
    assert big["headers"]["Content-Type"] == codec.MSGPACK and codec.MSGPACK in big["headers"]["Accept"]
    forced = request_parts(act(np.zeros(67), np.zeros(16)), "msgpack", 5.0)
    assert forced["headers"]["Content-Type"] == codec.MSGPACK


def test_float32_survives_json_and_msgpack_exactly():
    rng = np.random.default_rng(0)
    values = np.concatenate(
        [
            rng.standard_normal(1000) * 10.0 ** rng.integers(-30, 30, 1000),
            [np.finfo(np.float32).max, np.finfo(np.float32).tiny, 1e-45, -0.0],
        ]
    ).astype(np.float32)
    through_json = np.asarray(json.loads(json.dumps(codec.to_jsonable(values))), dtype=np.float32)
    assert through_json.tobytes() == values.tobytes()
    assert codec.unpackb(codec.packb(values)).tobytes() == values.tobytes()


def test_answers_decode_in_the_format_they_came_in():
    action = np.random.default_rng(1).standard_normal(21).astype(np.float32)

    def answer(request: httpx.Request) -> httpx.Response:
        if codec.MSGPACK in request.headers["accept"]:
            return httpx.Response(200, content=codec.packb({"action": action}), headers={"content-type": codec.MSGPACK})
        return httpx.Response(200, json={"action": action.tolist()})

    for wire in ("json", "msgpack"):
        with Client("http://x", wire=wire, transport=httpx.MockTransport(answer)) as client:
            got = client.act(np.zeros(67), np.zeros(16))
        assert got.tobytes() == action.tobytes() and got.flags.writeable


def test_stream_decoder_handles_split_chunks_in_both_formats():
    frame = {"type": "frame", "step": 0, "time": 0.025, "qpos": np.zeros(28), "action": np.ones(21, np.float32)}
    summary = {"type": "summary", "steps": 1, "return": None, "wall_time_s": 0.1, "steps_per_s": 10.0, "status": "done"}
    jsonl = b"".join(json.dumps(codec.to_jsonable(item)).encode() + b"\n" for item in (frame, summary))
    packed = codec.packb(frame) + codec.packb(summary)
    for content, kind in ((jsonl[:-1], codec.JSON), (packed, codec.MSGPACK)):
        decoder = StreamDecoder(kind, rollout_item)
        items = [item for i in range(0, len(content), 7) for item in decoder.feed(content[i : i + 7])]
        items += decoder.feed(b"", final=True)
        assert [type(i).__name__ for i in items] == ["Frame", "Summary"] and items[1].status == "done"


@pytest.mark.parametrize(
    ("dtype", "shape"),
    [("|O", [2]), ("<U3", [2]), ("V8", [2])],  # object pointers, unicode, raw void: never decoded
)
def test_the_codec_refuses_non_numeric_dtypes_of_the_right_size(dtype, shape):
    size = np.dtype(dtype).itemsize * int(np.prod(shape))  # passes the size check: only the dtype guard refuses
    message = codec.packb({"x": {"__ndarray__": True, "dtype": dtype, "shape": shape, "data": b"\x00" * size}})
    with pytest.raises(ValueError, match=r"array dtype .* is not allowed"):
        codec.unpackb(message)


def test_the_codec_refuses_to_encode_an_object_array():
    with pytest.raises(TypeError, match="cannot encode an array of dtype object"):
        codec.packb({"x": np.array([object(), object()], dtype=object)})
