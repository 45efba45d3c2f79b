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


def test_robot_of_and_parts_of() -> None:
    assert topics.robot_of("mrc/r7/stick") == "r7"
    assert topics.robot_of("mrc/round1/done/stick") == "round1"
    assert topics.parts_of("mrc/g/done/stick", topics.topic("done")) == {"service": "stick"}
    assert topics.parts_of("mrc/g/stick", topics.topic("stick")) == {}
    for bad in ("ros/r1/stick", "mrc", "mrc//stick", "mrc/r1"):
        with pytest.raises(UnknownTopicError):
            topics.robot_of(bad)
    with pytest.raises(UnknownTopicError):
        topics.parts_of("mrc/g/done", topics.topic("done"))


def test_no_key_expression_is_spelled_outside_the_registry() -> None:
    """Every key comes from schemas/topics.py: a string literal (or f-string) that begins
    with `mrc/` anywhere else in the packages is a second spelling of the wire contract."""
    import ast
    from pathlib import Path

    root = Path(topics.__file__).resolve().parents[1]
    found = []
    for pkg in ("schemas", "services", "mrc_cli"):
        for path in sorted((root / pkg).rglob("*.py")):
            if path.name == "topics.py" and path.parent.name == "schemas":
                continue
            tree = ast.parse(path.read_text(encoding="utf-8"))
            docs = {
                id(n.body[0].value)
                for n in ast.walk(tree)
                if isinstance(n, ast.Module | ast.ClassDef | ast.FunctionDef)
                and n.body
                and isinstance(n.body[0], ast.Expr)
            }
            for node in ast.walk(tree):
                if (
                    isinstance(node, ast.Constant)
                    and isinstance(node.value, str)
                    and node.value.startswith(f"{topics.ROOT}/")
                    and id(node) not in docs
                ):
                    found.append(f"{path.relative_to(root)}:{node.lineno}: {node.value!r}")
    assert not found, "key expressions spelled outside schemas/topics.py:\n" + "\n".join(found)
