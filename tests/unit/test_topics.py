"""The topic registry: keys, parsing and refusal of bad names."""

from __future__ import annotations

import pytest

from schemas import topics
from schemas.errors import UnknownTopicError


def test_keys() -> None:
    assert topics.key("stick") == "mrc/r1/stick"
    assert topics.key("motor", "bot7") == "mrc/bot7/motor"
    assert topics.key("done", service="controller") == "mrc/r1/done/controller"
    assert topics.alive_key("controller") == "mrc/r1/alive/controller"


def test_parse_key_round_trip() -> None:
    for name, t in topics.TOPICS.items():
        k = t.key("rx", service="s") if "{service}" in t.template else t.key("rx")
        robot, found = topics.parse_key(k)
        assert (robot, found.name) == ("rx", name)


def test_parse_alive() -> None:
    assert topics.parse_alive("mrc/r1/alive/simulator") == ("r1", "simulator")
    assert topics.parse_alive("mrc/r1/stick") is None


@pytest.mark.parametrize("bad", ["stick", "mrc/r1", "mrc/r1/bogus", "ros/r1/stick", "mrc/r1/done"])
def test_parse_key_refuses(bad: str) -> None:
    with pytest.raises(UnknownTopicError):
        topics.parse_key(bad)


@pytest.mark.parametrize("robot", ["", "a/b", "r*", "x$"])
def test_bad_robot_ids(robot: str) -> None:
    with pytest.raises(UnknownTopicError):
        topics.key("stick", robot)


def test_missing_placeholder() -> None:
    with pytest.raises(UnknownTopicError, match="service"):
        topics.key("done")


def test_wildcard() -> None:
    assert topics.topic("done").wildcard("r1") == "mrc/r1/done/*"
    assert topics.topic("stick").wildcard() == "mrc/*/stick"
