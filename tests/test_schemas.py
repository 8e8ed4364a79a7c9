"""The codec: every model round-trips; bad payloads raise DecodeError and nothing else."""

from __future__ import annotations

import json
import math

import jsonschema
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import schemas as s
from schemas import keys
from tests.samples import MODELS, all_messages

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
vec10 = st.lists(finite, min_size=10, max_size=10)
json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | finite | st.text(max_size=20),
    lambda children: (
        st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=10), children, max_size=5)
    ),
    max_leaves=20,
)


def test_every_contract_message_has_a_model():
    contract = {
        "JointState",
        "Wrench",
        "CompressedImage",
        "JointCommand",
        "RobotStatus",
        "SimTruth",
        "VrInput",
        "TeleopSession",
        "HandoverRequest",
        "HandoverResponse",
        "PolicyStatus",
        "RecoveryEvent",
        "ControlRequest",
        "ControlReply",
        "SimResetRequest",
        "SimResetReply",
        "PolicyRunRequest",
        "PolicyRunReply",
    }
    assert contract <= set(MODELS)


@pytest.mark.parametrize("msg", all_messages(), ids=lambda m: type(m).__name__)
def test_round_trip_and_schema(msg: s.Message):
    data = s.encode(msg)
    back = s.decode(type(msg), data)
    assert back == msg
    assert s.encode(back) == data
    schema = s.json_schema(type(msg))
    assert schema["title"] == s.schema_name(type(msg))
    jsonschema.validate(json.loads(data), schema)


def test_image_is_foxglove_compressed_image():
    from tests.samples import jpeg_bytes

    jpeg = jpeg_bytes(8, 8)
    img = s.CompressedImage.make(1_500_000_000_000_000_123, "head", jpeg)
    wire = json.loads(s.encode(img))
    assert set(wire) >= {"timestamp", "frame_id", "format", "data"}
    assert wire["timestamp"] == {"sec": 1_500_000_000, "nsec": 123}
    import base64

    assert base64.b64decode(wire["data"], validate=True) == jpeg  # standard b64
    assert s.schema_name(s.CompressedImage) == "foxglove.CompressedImage"
    assert s.json_schema(s.CompressedImage)["properties"]["data"]["contentEncoding"] == "base64"
    assert img.stamp_ns == 1_500_000_000_000_000_123


def _joint_state_dict() -> dict:
    return json.loads(s.encode(all_messages()[0]))


@pytest.mark.parametrize(
    "mutate, reason",
    [
        (lambda d: d.update(position=d["position"][:9]), "invalid"),
        (lambda d: d.update(velocity=d["velocity"] + [0.0]), "invalid"),
        (lambda d: d.update(effort=["1.0"] * 10), "invalid"),
        (lambda d: d.update(tick=-1), "invalid"),
        (lambda d: d.update(unknown_field=1), "invalid"),
        (lambda d: d.pop("position"), "invalid"),
    ],
)
def test_wrong_shapes_are_rejected(mutate, reason):
    d = _joint_state_dict()
    mutate(d)
    with pytest.raises(s.DecodeError) as err:
        s.decode(s.JointState, json.dumps(d).encode())
    assert err.value.reason == reason


@pytest.mark.parametrize("bad", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_nan_and_inf_are_rejected(bad):
    text = s.encode(all_messages()[1]).decode().replace('"force":[1.0', f'"force":[{bad}')
    with pytest.raises(s.DecodeError):
        s.decode(s.Wrench, text.encode())


def test_nan_cannot_be_constructed():
    with pytest.raises(ValueError):
        s.Wrench(force=[math.nan, 0.0, 0.0], torque=[0.0, 0.0, 0.0])


def test_unknown_enum_is_rejected():
    d = json.loads(s.encode(all_messages()[3]))
    d["source"] = "autopilot"
    with pytest.raises(s.DecodeError, match="source"):
        s.decode(s.JointCommand, json.dumps(d).encode())


def test_oversize_is_rejected_before_parsing():
    with pytest.raises(s.DecodeError) as err:
        s.decode(s.JointState, b" " * (s.JointState.MAX_BYTES + 1))
    assert err.value.reason == "oversize"
    with pytest.raises(s.DecodeError) as err:
        s.decode(s.CompressedImage, b"x" * (10 * 1024 * 1024))
    assert err.value.reason == "oversize"


@settings(max_examples=300, deadline=None)
@given(payload=st.binary(max_size=2048), name=st.sampled_from(sorted(MODELS)))
def test_random_bytes_only_raise_decode_error(payload, name):
    try:
        s.decode(MODELS[name], payload)
    except s.DecodeError:
        pass


@settings(max_examples=300, deadline=None)
@given(
    value=json_values,
    name=st.sampled_from(sorted(MODELS)),
    field_index=st.integers(min_value=0, max_value=50),
)
def test_mutated_fields_decode_or_raise_decode_error(value, name, field_index):
    model = MODELS[name]
    sample = next(m for m in all_messages() if type(m) is model)
    d = json.loads(s.encode(sample))
    field = sorted(d)[field_index % len(d)]
    d[field] = value
    try:
        msg = s.decode(model, json.dumps(d).encode())
    except s.DecodeError:
        return
    jsonschema.validate(json.loads(s.encode(msg)), s.json_schema(model))


@settings(max_examples=200, deadline=None)
@given(
    pos=vec10,
    vel=vec10,
    eff=vec10,
    seq=st.integers(0, 2**62),
    tick=st.none() | st.integers(0, 2**63 - 1),  # int64: what the schema holds
)
def test_joint_state_round_trips(pos, vel, eff, seq, tick):
    msg = s.JointState(position=pos, velocity=vel, effort=eff, seq=seq, tick=tick)
    assert s.decode(s.JointState, s.encode(msg)) == msg


@settings(max_examples=200, deadline=None)
@given(
    pos=vec10,
    source=st.sampled_from(list(s.CommandSource)),
    sender=st.text(min_size=1, max_size=30),
)
def test_joint_command_round_trips(pos, source, sender):
    msg = s.JointCommand(position=pos, source=source, sender=sender)
    assert s.decode(s.JointCommand, s.encode(msg)) == msg


@settings(max_examples=100, deadline=None)
@given(tail=st.binary(max_size=4096), stamp=st.integers(0, 2**63 - 1))
def test_image_round_trips(tail, stamp):
    from tests.samples import jpeg_bytes

    data = jpeg_bytes(8, 8) + tail  # bytes after the image's end are the image's business
    msg = s.CompressedImage.make(stamp, "gripper", data)
    back = s.decode(s.CompressedImage, s.encode(msg))
    assert back.data == data and back.stamp_ns == stamp


def _jpeg_bomb(side: int = 12000) -> bytes:
    """A 632-byte JPEG whose frame header declares side x side pixels, behind a legal
    0xFF fill byte (which the old header walk took for the end of the headers)."""
    from tests.samples import jpeg_bytes

    small = jpeg_bytes(8, 8)
    i = small.index(b"\xff\xc0")
    size = side.to_bytes(2, "big") * 2
    return small[:i] + b"\xff" + small[i : i + 5] + size + small[i + 9 :]


def test_an_image_that_declares_too_many_pixels_is_refused_before_decoding():
    import base64

    from schemas.images import image_problem, jpeg_size, png_size
    from schemas.wire import ImageHeader
    from services.observation import ImageError, decode_image

    bomb = _jpeg_bomb()
    assert jpeg_size(bomb) == (12000, 12000)
    assert "12000x12000 image is refused" in image_problem(bomb, "jpeg")
    header = ImageHeader(timestamp=s.Time(sec=1, nsec=0), frame_id="gripper", format="jpeg")
    with pytest.raises(s.DecodeError, match="refused"):  # the binary wire path
        s.from_wire(s.CompressedImage, bomb, header.model_dump_json().encode())
    doc = json.loads(s.encode(s.CompressedImage.make(5, "gripper", _jpeg_bomb(64))))
    doc["data"] = base64.b64encode(bomb).decode()
    with pytest.raises(s.DecodeError, match="refused"):  # the JSON path
        s.decode(s.CompressedImage, json.dumps(doc).encode())
    with pytest.raises(ImageError, match="refused"):  # and the decoder itself
        decode_image(bomb, (96, 128))
    with pytest.raises(ImageError, match="size header"):
        decode_image(b"\xff\xd8\xff\xd9", (96, 128))
    assert png_size(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + (3).to_bytes(4, "big") * 2) == (3, 3)


def test_keys_are_functions_of_the_robot_id():
    assert keys.joints("ghost-01") == "robot/ghost-01/state/joints"
    assert keys.cmd_joints("g2") == "robot/g2/cmd/joints"
    assert keys.supervisor_recovery("g2") == "supervisor/g2/recovery"
    assert keys.alive("sim_robot", "ghost-01") == "alive/sim_robot/ghost-01"
    for bad in ["", "a/b", "robot*", "x y", "$a", "a?"]:
        with pytest.raises(ValueError):
            keys.joints(bad)
    topic = keys.topic_for_key("robot/g9/camera/head", "g9")
    assert topic is not None and topic.model is s.CompressedImage and topic.rate_hz == 10.0
    assert keys.topic_for_key("robot/g9/nothing", "g9") is None


def test_image_wire_path_is_the_jpeg_itself():
    import cv2
    import numpy as np

    from tests.samples import jpeg_bytes

    jpeg = jpeg_bytes(48, 64)
    msg = s.CompressedImage.make(123_000_000_456, "gripper", jpeg)
    msg.seq = 9
    wire = s.to_wire(msg)
    assert wire.payload == jpeg and wire.encoding == "image/jpeg"
    img = cv2.imdecode(np.frombuffer(wire.payload, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (48, 64, 3)
    back = s.from_wire(s.CompressedImage, wire.payload, wire.attachment)
    assert back == msg
    # a JSON foxglove.CompressedImage from a foreign publisher (no attachment) works too
    assert s.from_wire(s.CompressedImage, s.encode(msg)) == msg


HEADER = b'{"seq":0,"timestamp":{"sec":0,"nsec":0},"frame_id":"c","format":"jpeg"}'


@pytest.mark.parametrize(
    "payload, attachment",
    [
        (b"GIF89a not a jpeg", None),
        (b"GIF89a not a jpeg", HEADER),
        (b"\xff\xd8\xff", HEADER.replace(b"jpeg", b"gif")),
        (b"\xff\xd8\xff", b"garbage"),
        (b"\xff\xd8\xff", b"{}" + b" " * 5000),
        (b"\xff\xd8\xff" + bytes(9 * 1024 * 1024), HEADER),
    ],
)
def test_bad_binary_images_are_rejected(payload, attachment):
    with pytest.raises(s.DecodeError):
        s.from_wire(s.CompressedImage, payload, attachment)


def test_non_images_travel_as_json():
    msg = all_messages()[0]
    wire = s.to_wire(msg)
    assert wire.encoding == "application/json" and wire.attachment is None
    assert wire.payload == s.encode(msg)


def test_every_recorded_schema_is_one_foxglove_can_parse():
    """Each channel the recorder writes carries foxglove_schema(): Foxglove's parser walk
    takes it (pydantic's raw schema, with $ref and anyOf, it refuses), and it describes
    the same fields."""
    from tests.foxglove_walk import Unsupported, walk

    refused = 0
    for topic in keys.TOPICS:
        fox = s.foxglove_schema(topic.model)
        assert "$defs" not in json.dumps(fox) and "anyOf" not in json.dumps(fox)
        assert walk(fox, s.schema_name(topic.model)) >= len(topic.model.model_fields)
        assert set(fox["properties"]) == set(s.json_schema(topic.model)["properties"])
        try:
            walk(s.json_schema(topic.model), topic.name)
        except Unsupported:
            refused += 1
    assert refused >= len(keys.TOPICS) - 2  # the raw schemas fail (Wrench, images pass)
    img = s.foxglove_schema(s.CompressedImage)["properties"]
    assert img["data"] == {"type": "string", "contentEncoding": "base64",
                           "description": "Compressed image data"}  # fmt: skip
    assert img["timestamp"]["properties"]["sec"]["type"] == "integer"
    status = s.foxglove_schema(s.RobotStatus)["properties"]
    assert status["owner"]["type"] == "string" and status["mode"]["type"] == "string"
    assert status["mode"]["enum"] == ["idle", "commanded", "holding", "fault"]
