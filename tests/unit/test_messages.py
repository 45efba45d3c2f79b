"""Wire messages: round trip, JSON Schema, and refusal of bad values."""

from __future__ import annotations

import json
import math

import jsonschema
import pytest
from hypothesis import given
from hypothesis import strategies as st

from schemas import messages as m
from schemas.codec import decode, encode
from schemas.errors import DecodeError, UnknownTopicError
from schemas.export import all_schemas, model_schema
from schemas.topics import TOPICS
from tests.support.samples import SAMPLES


def test_every_topic_has_a_sample() -> None:
    assert set(SAMPLES) == set(TOPICS)


@pytest.mark.parametrize("name", sorted(TOPICS))
def test_round_trip(name: str) -> None:
    msg = SAMPLES[name]
    key = (
        TOPICS[name].key("r1", service="x")
        if "{service}" in TOPICS[name].template
        else TOPICS[name].key("r1")
    )
    back = decode(key, encode(msg))
    assert back == msg
    assert type(back) is TOPICS[name].model


@pytest.mark.parametrize("name", sorted(TOPICS))
def test_json_schema_accepts_the_encoding(name: str) -> None:
    schema = model_schema(TOPICS[name].model)
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.validate(json.loads(encode(SAMPLES[name])), schema)


@pytest.mark.parametrize("name", sorted(TOPICS))
def test_json_schema_refuses_unknown_fields(name: str) -> None:
    schema = model_schema(TOPICS[name].model)
    bad = {**json.loads(encode(SAMPLES[name])), "bogus": 1}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, schema)


def test_all_schemas_named_by_topic() -> None:
    s = all_schemas()
    assert s["stick"]["title"] == "StickInput"
    assert s["stick"]["properties"]["left"]["maximum"] == 1.0


@pytest.mark.parametrize("name", sorted(TOPICS))
def test_seq_and_t_required(name: str) -> None:
    for fieldname in ("seq", "t"):
        data = json.loads(encode(SAMPLES[name]))
        del data[fieldname]
        with pytest.raises(DecodeError) as err:
            decode(name, json.dumps(data))
        assert err.value.field == fieldname
        assert err.value.topic == name


@pytest.mark.parametrize(
    ("payload", "field"),
    [
        (b"not json", "<payload>"),
        (b'{"seq":0,"t":0,"left":0,"right":0,"extra":1}', "extra"),
        (b'{"seq":0,"t":0,"left":NaN,"right":0}', "left"),
        (b'{"seq":0,"t":0,"left":0,"right":Infinity}', "right"),
        (b'{"seq":0,"t":0,"left":1.5,"right":0}', "left"),
        (b'{"seq":0,"t":0,"left":0,"right":-1.01}', "right"),
        (b'{"seq":-1,"t":0,"left":0,"right":0}', "seq"),
        (b'{"seq":0,"t":0,"left":"0.5","right":0}', "left"),
        (b'{"seq":0,"t":0,"left":0}', "right"),
        (b"[1, 2]", "<payload>"),
    ],
)
def test_bad_stick_payloads_name_the_field(payload: bytes, field: str) -> None:
    with pytest.raises(DecodeError) as err:
        decode("mrc/r1/stick", payload)
    assert err.value.field == field
    assert err.value.topic == "mrc/r1/stick"
    assert "mrc/r1/stick" in str(err.value)
    assert field in str(err.value)


def test_nan_refused_in_every_float_field_of_truth() -> None:
    base = json.loads(encode(SAMPLES["truth"]))
    for k, v in base.items():
        if isinstance(v, float):
            with pytest.raises(DecodeError) as err:
                decode("truth", json.dumps({**base, k: math.nan}))
            assert err.value.field == k


def test_ir_lengths_must_agree() -> None:
    with pytest.raises(DecodeError) as err:
        decode("ir", b'{"seq":0,"t":0,"ranges":[0.1],"angles":[0.1,0.2]}')
    assert "ranges has 1" in err.value.reason


def test_ir_negative_range_refused() -> None:
    with pytest.raises(DecodeError) as err:
        decode("ir", b'{"seq":0,"t":0,"ranges":[-0.1],"angles":[0.1]}')
    assert err.value.field == "ranges.0"


def test_unknown_topic() -> None:
    with pytest.raises(UnknownTopicError):
        decode("mrc/r1/nonsense", b"{}")
    with pytest.raises(UnknownTopicError):
        decode("nonsense", b"{}")


def test_messages_are_frozen() -> None:
    msg = SAMPLES["stick"]
    with pytest.raises(Exception, match="frozen"):
        msg.left = 0.0  # type: ignore[misc]


@given(
    left=st.floats(-1, 1),
    right=st.floats(-1, 1),
    seq=st.integers(0, 2**40),
    t=st.floats(0, 1e6),
    deadman=st.booleans(),
)
def test_stick_round_trip_property(
    left: float, right: float, seq: int, t: float, deadman: bool
) -> None:
    msg = m.StickInput(seq=seq, t=t, left=left, right=right, deadman=deadman)
    assert decode("stick", encode(msg)) == msg
