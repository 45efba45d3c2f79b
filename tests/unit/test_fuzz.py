"""Bad input, fuzzed (hypothesis): decoders, course and config loaders raise only their typed
errors naming the field; no stick stream, however bad, makes a non-finite or over-limit torque.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from schemas.codec import decode, encode
from schemas.config import Config, config_from_data, load_config
from schemas.course import course_from_data, course_path, load_course_text
from schemas.errors import ConfigError, CourseError, DecodeError
from schemas.messages import CONDITIONS, StickInput
from schemas.topics import TOPICS
from services.controller.core import ControllerBatch

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
NAMES = sorted(TOPICS)

# ------------------------------------------------------------------ strategies

scalars = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
)
json_values = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=5)
    ),
    max_leaves=15,
)


def fields_of(name: str) -> list[str]:
    return list(TOPICS[name].model.model_fields)


@st.composite
def message_like(draw: st.DrawFn, name: str) -> dict[str, Any]:
    """A JSON object with some of the topic's own field names (so validation goes deep),
    values arbitrary or plausible, and now and then a stranger field."""
    fields = fields_of(name)
    chosen = draw(st.lists(st.sampled_from(fields), unique=True, max_size=len(fields)))
    plausible = (
        st.integers(min_value=0, max_value=10)
        | st.floats(min_value=-2.0, max_value=2.0)
        | st.lists(st.none() | st.floats(min_value=0.0, max_value=0.3), max_size=9)
        | st.sampled_from(["a3", "start", "collision", "stick", "instant"])
    )
    obj = {f: draw(plausible | json_values) for f in chosen}
    if draw(st.booleans()):
        obj[draw(st.text(min_size=1, max_size=8))] = draw(json_values)
    return obj


def check_decode(name: str, payload: bytes, keys: set[str]) -> None:
    """decode() either gives a message that survives a round trip, or a DecodeError naming
    the topic and a field (the payload as a whole, a field of the model, or a stray key)."""
    where = TOPICS[name].key("r1", service="x") if "{service}" in TOPICS[name].template else name
    try:
        msg = decode(where, payload)
    except DecodeError as exc:
        err = exc
    else:
        assert isinstance(msg, TOPICS[name].model)
        assert decode(where, encode(msg)) == msg
        return
    assert err.topic == where
    head = err.field.split(".")[0]
    assert err.field == "<payload>" or head in fields_of(name) or head in keys, err
    assert str(err).startswith(f"{where}: field '{err.field}': ")


# ------------------------------------------------------------------ decoders


@FUZZ
@given(name=st.sampled_from(NAMES), payload=st.binary(max_size=200))
@example(name="stick", payload=b"\xff\xfe{")
@example(name="ir", payload=b"[" * 5000)
@example(name="motor", payload=b'{"seq": 0, "t": 1e999, "torque_l": 0, "torque_r": 0}')
def test_every_decoder_takes_arbitrary_bytes(name: str, payload: bytes) -> None:
    check_decode(name, payload, set())


@FUZZ
@given(name=st.sampled_from(NAMES), value=json_values)
def test_every_decoder_takes_arbitrary_json(name: str, value: Any) -> None:
    keys = set(value) if isinstance(value, dict) else set()
    check_decode(name, json.dumps(value).encode(), keys)


@FUZZ
@given(data=st.data(), name=st.sampled_from(NAMES))
def test_every_decoder_takes_objects_shaped_like_its_message(
    data: st.DataObject, name: str
) -> None:
    obj = data.draw(message_like(name))
    check_decode(name, json.dumps(obj).encode(), set(obj))


def test_ir_length_mismatch_names_both_fields() -> None:
    with pytest.raises(DecodeError) as err:
        decode("ir", b'{"seq": 0, "t": 0, "ranges": [0.1], "angles": []}')
    assert "ranges has 1 entries but angles has 0" in str(err.value)


# ------------------------------------------------------------------ courses

point = st.tuples(
    st.floats(min_value=-5, max_value=5) | st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-5, max_value=5),
).map(list)
course_like = st.fixed_dictionaries(
    {},
    optional={
        "name": st.text(max_size=8) | json_values,
        "walls": st.lists(st.lists(point, max_size=4), max_size=3) | json_values,
        "obstacles": st.lists(st.lists(point, max_size=5), max_size=2),
        "start": st.fixed_dictionaries(
            {"x": st.floats(min_value=-1, max_value=1), "y": st.floats(min_value=-1, max_value=1)}
        )
        | json_values,
        "goal": st.lists(point, min_size=2, max_size=2) | json_values,
        "centreline": st.lists(point, max_size=4),
        "time_limit": st.floats() | json_values,
        "extra": json_values,
    },
)


def check_course(text: str) -> None:
    try:
        course = load_course_text(text, "fuzz.yaml")
    except CourseError as exc:
        err = exc
    else:
        # Accepted: finite geometry, no zero-length wall, the start clear of every wall.
        assert np.isfinite(course.segments).all()
        assert (np.linalg.norm(course.segments[:, 1] - course.segments[:, 0], axis=1) > 0).all()
        assert course.clearance(course.start.x, course.start.y, 0.11) > 0.0
        return
    assert err.source == "fuzz.yaml"
    assert err.field
    assert str(err).startswith("fuzz.yaml: field ")


@FUZZ
@given(data=course_like)
def test_course_loader_takes_arbitrary_course_data(data: dict[str, Any]) -> None:
    check_course(yaml.safe_dump(data))


@FUZZ
@given(text=st.text(max_size=300))
@example(text="walls: [[[0, 0], [1, 0]]]\nstart: {x: .nan, y: 0}")
@example(text="{name: x, walls: &a [*a]}")
def test_course_loader_takes_arbitrary_text(text: str) -> None:
    check_course(text)


@pytest.mark.parametrize("text", ["name: 2001-13-45", "[" * 2000 + "]" * 2000])
def test_course_loader_yaml_that_pyyaml_cannot_build(text: str) -> None:
    check_course(text)


@pytest.mark.parametrize("text", ["reference: {c_phi: 2001-13-45}", "[" * 2000 + "]" * 2000])
def test_config_file_yaml_that_pyyaml_cannot_build(tmp_path: Path, text: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError):
        load_config(path)


def corridor_data() -> dict[str, Any]:
    data = yaml.safe_load(course_path("corridor").read_text())
    assert isinstance(data, dict)
    return data


@pytest.mark.parametrize(
    ("change", "field", "reason"),
    [
        (lambda d: d["walls"][0].insert(1, d["walls"][0][0]), "walls.0", "zero length"),
        (lambda d: d["walls"][1].__setitem__(2, [math.nan, 1.0]), "walls.1.2.0", "finite"),
        (lambda d: d["centreline"].__setitem__(1, [3.0, math.inf]), "centreline.1.1", "finite"),
        (lambda d: d.__setitem__("start", {"x": 0.0, "y": 0.3}), "start", "inside a wall"),
        (lambda d: d.__setitem__("start", {"x": -0.6, "y": 0.0}), "start", "inside a wall"),
        (lambda d: d.__setitem__("goal", [[6.0, 2.0], [6.0, 2.0]]), "goal", "zero length"),
    ],
    ids=[
        "zero-length-wall",
        "nan-point",
        "inf-centreline",
        "start-in-wall",
        "start-behind",
        "zero-goal",
    ],
)
def test_bad_courses_refused_with_the_reason(change: Any, field: str, reason: str) -> None:
    data = corridor_data()
    change(data)
    with pytest.raises(CourseError) as err:
        course_from_data(data, "bad.yaml")
    assert err.value.field == field
    assert reason in err.value.reason
    # And the same through the text loader, as a log attachment would come.
    with pytest.raises(CourseError, match=reason):
        load_course_text(yaml.safe_dump(data), "bad.yaml")


# ------------------------------------------------------------------ configs

SECTIONS = {name: list(type(getattr(Config(), name)).model_fields) for name in Config.model_fields}


@st.composite
def config_like(draw: st.DrawFn) -> Any:
    if draw(st.integers(0, 9)) == 0:
        return draw(json_values)
    out: dict[str, Any] = {}
    for section in draw(st.lists(st.sampled_from(list(SECTIONS)), unique=True)):
        fields = SECTIONS[section]
        keys = draw(st.lists(st.sampled_from(fields), unique=True, max_size=3))
        value = st.floats() | st.integers(-5, 10**400) | st.lists(st.floats(), max_size=3)
        out[section] = {k: draw(value | json_values) for k in keys}
    if draw(st.booleans()):
        out[draw(st.text(max_size=6))] = draw(json_values)
    return out


@FUZZ
@given(data=config_like())
@example(data={"reference": {"sensor_angles_deg": [math.nan, 70.0]}})
@example(data={"reference": {"m": 3}})
@example(data={"plant": {"encoder_ppr": 10**400}})
@example(data={"object": {"mu_kinetic": 0.9}})
@example(data={".": None})
def test_config_loader_takes_arbitrary_data(data: Any) -> None:
    try:
        cfg = config_from_data(data, "fuzz.toml")
    except ConfigError as exc:
        err = exc
    else:
        assert math.isfinite(cfg.accel_limit)
        assert cfg.accel_limit > 0.0
        return
    assert err.source == "fuzz.toml"
    assert err.field
    head = err.field.split(".")[0]
    top = {str(k) for k in data} if isinstance(data, dict) else set()
    # A key may itself hold dots ('.' names the key '.'): it is named whole.
    named_key = any(err.field == k or err.field.startswith(f"{k}.") for k in top)
    assert err.field == "<root>" or head in SECTIONS or named_key, err


# ------------------------------------------------------------------ the stick path

valid_stick = st.builds(
    lambda s, left, right, dm: encode(StickInput(seq=s, t=0.0, left=left, right=right, deadman=dm)),
    st.integers(0, 10**6),
    st.floats(-1.0, 1.0),
    st.floats(-1.0, 1.0),
    st.booleans(),
)
bad_stick = (
    st.binary(max_size=40)
    | st.builds(
        lambda left, right: json.dumps({"seq": 0, "t": 0.0, "left": left, "right": right}).encode(),
        st.floats(allow_nan=True, allow_infinity=True) | json_values,
        st.floats(allow_nan=True, allow_infinity=True) | json_values,
    )
    | st.sampled_from(
        [
            b'{"seq": 0, "t": 0, "left": 1e999, "right": 0}',
            b'{"seq": 0, "t": 0, "left": NaN, "right": 1}',
            b'{"seq": 0, "t": 0, "left": 1.0000001, "right": -1}',
            b'{"seq": -1, "t": 0, "left": 1, "right": 1}',
            b'{"seq": 0, "t": 0, "left": "1", "right": 1}',
        ]
    )
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    condition=st.sampled_from(CONDITIONS),
    stream=st.lists(
        st.tuples(
            valid_stick | bad_stick,
            st.integers(-450, 450),  # encoder counts per 1 ms period: up to ~70 rad/s a wheel
            st.integers(-450, 450),
            st.booleans(),  # a wall in sight of every sensor this period
        ),
        min_size=1,
        max_size=250,
    ),
)
def test_fuzzed_stick_stream_never_gives_a_bad_torque(
    condition: str, stream: list[tuple[bytes, int, int, bool]]
) -> None:
    """As the controller node does it: decode, drop what fails (the last good input stays),
    a released deadman is zero sticks; then one ControllerBatch step per payload."""
    cfg = Config()
    limit = cfg.servo.torque_limit
    batch = ControllerBatch(cfg, [condition])
    n_ir = 4 * cfg.reference.m
    sticks = np.zeros((1, 2))
    counts = np.zeros((1, 2), dtype=np.int64)
    rejected = 0
    for payload, dl, dr, wall in stream:
        try:
            msg = decode("stick", payload)
        except DecodeError:
            rejected += 1
        else:
            assert isinstance(msg, StickInput)
            sticks = np.array([[msg.left, msg.right]]) if msg.deadman else np.zeros((1, 2))
        counts = counts + np.array([[dl, dr]])
        ranges = np.full((1, n_ir), 0.12 if wall else np.nan)
        step = batch.step(sticks, ranges, counts, cfg.timing.control_period)
        assert np.isfinite(step.torque).all()
        assert (np.abs(step.torque) <= limit + 1e-12).all(), step.torque
        for v in (step.ref.v, step.ref.omega, step.ref.mass):
            assert np.isfinite(v).all()
    assert rejected <= len(stream)
