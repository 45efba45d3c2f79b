"""Sweep specs: --set ranges and lists, --random, sweep files, refusals naming the field,
and points that fail Eq. (15) or passability marked in the plan (nothing runs here)."""

from __future__ import annotations

from pathlib import Path

import pytest

from schemas.errors import ConfigError, CourseError
from services.sweep.plan import make_plan, norm, row_key
from services.sweep.spec import (
    SweepArgs,
    SweepSpec,
    build_spec,
    parse_seeds,
    parse_set,
    point_configs,
    points,
    read_sweep_file,
)

ROOT = Path(__file__).resolve().parents[2]


def test_range_is_inclusive_and_list_keeps_order() -> None:
    a = parse_set("reference.alpha=2:8:7")
    assert a.values == (2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0)
    assert a.box == (2.0, 8.0)
    n = parse_set("reference.n=6,2,4")
    assert n.values == (6, 2, 4)
    assert n.box is None
    # An int field's integral range points are ints.
    assert parse_set("reference.n=2:6:3").values == (2, 4, 6)


def test_values_of_other_types() -> None:
    assert parse_set("object.planar=true,false").values == (True, False)
    assert parse_set("robot.footprint=body,body+wheels").values == ("body", "body+wheels")
    angles = parse_set("reference.sensor_angles_deg=[30,60],[40,70]")
    assert angles.values == ((30, 60), (40, 70))


def test_grid_is_the_product_in_axis_order() -> None:
    spec = build_spec(SweepArgs(sets=("reference.alpha=2,4", "reference.n=2:6:3")))
    assert points(spec) == [
        {"reference.alpha": a, "reference.n": n} for a in (2, 4) for n in (2, 4, 6)
    ]


def test_random_samples_the_box_reproducibly() -> None:
    args = SweepArgs(sets=("reference.alpha=2:8:7", "reference.n=2:6:3"), random=20)
    a, b = points(build_spec(args)), points(build_spec(args))
    assert a == b
    assert len(a) == 20
    assert all(2.0 <= p["reference.alpha"] <= 8.0 for p in a)  # type: ignore[operator]
    assert all(isinstance(p["reference.n"], int) and 2 <= p["reference.n"] <= 6 for p in a)
    assert len({p["reference.alpha"] for p in a}) == 20  # not the grid's 7 values
    other = points(build_spec(SweepArgs(sets=args.sets, random=20, random_seed=5)))
    assert other != a


def test_seeds_and_operators() -> None:
    assert parse_seeds("1-3,7,2") == (1, 2, 3, 7)
    with pytest.raises(ConfigError, match="--seeds"):
        parse_seeds("x")
    assert build_spec(SweepArgs(operators="3")).operators == ("1", "2", "3")
    with pytest.raises(ConfigError, match="participant:P01"):
        build_spec(SweepArgs(operators="participant:P01"))
    with pytest.raises(ConfigError, match="--conditions"):
        build_spec(SweepArgs(conditions="a5"))


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("reference.alhpa=1,2", "reference.alhpa"),
        ("refrence.alpha=1", "refrence.alpha"),
        ("reference=1", "reference"),
        ("reference.alpha=abc", "reference.alpha"),
        ("reference.alpha=-1,2", "reference.alpha"),  # NonNeg refuses -1
        ("reference.n=2:5:3", "reference.n"),  # 3.5 is not an int
        ("robot.footprint=1:2:2", "robot.footprint"),  # a range of a string field
        ("object.delta_deg=80,95", "object.delta_deg"),
    ],
)
def test_bad_paths_and_values_name_the_field(text: str, field: str) -> None:
    with pytest.raises(ConfigError) as err:
        point_configs(build_spec(SweepArgs(sets=(text,))), "--set")
    assert err.value.field == field
    assert f"field '{field}'" in str(err.value)


def test_a_section_check_names_the_swept_fields() -> None:
    # m = 3 with two sensor angles: the reference section's own validator refuses it.
    with pytest.raises(ConfigError) as err:
        point_configs(build_spec(SweepArgs(sets=("reference.m=2,3",))), "--set")
    assert err.value.field == "reference.m"
    assert "sensor_angles_deg" in err.value.reason


def test_point_values_are_the_configs() -> None:
    [(p, cfg)] = point_configs(build_spec(SweepArgs(sets=("reference.n=4.0",))), "--set")
    assert p == {"reference.n": 4}
    assert cfg.reference.n == 4


def test_keys_compare_numbers_by_value() -> None:
    assert norm(4) == norm(4.0)
    assert row_key({"a": 4}, "c", 1, "1", "a2") == row_key({"a": 4.0}, "c", 1, "1", "a2")


def test_sweep_file_toml_and_yaml(tmp_path: Path) -> None:
    toml = tmp_path / "s.toml"
    toml.write_text(
        'operators = "1,2"\nconditions = ["a2"]\nseeds = "1-2"\nrandom = 0\n'
        "[set]\n"
        '"reference.alpha" = "2:8:4"\n'
        '"reference.n" = [2, 4]\n'
        '"reference.beta" = {start = 5, stop = 15, count = 3}\n'
    )
    spec = build_spec(SweepArgs(), read_sweep_file(toml), str(toml))
    assert spec.operators == ("1", "2")
    assert spec.conditions == ("a2",)
    assert spec.seeds == (1, 2)
    assert [a.path for a in spec.axes] == ["reference.alpha", "reference.n", "reference.beta"]
    assert len(points(spec)) == 4 * 2 * 3
    yaml = tmp_path / "s.yaml"
    yaml.write_text(
        "operators: [1, 2]\nconditions: a2\nseeds: [1, 2]\nset:\n"
        "  reference.alpha: '2:8:4'\n  reference.n: [2, 4]\n"
        "  reference.beta: {start: 5, stop: 15, count: 3}\n"
    )
    assert build_spec(SweepArgs(), read_sweep_file(yaml), str(yaml)) == spec
    # The command line overrides the file: a --set of the same path replaces its axis.
    over = build_spec(SweepArgs(sets=("reference.n=6",), operators="3"), read_sweep_file(toml))
    assert over.operators == ("1", "2", "3")
    assert next(a for a in over.axes if a.path == "reference.n").values == (6,)


def test_bad_sweep_files_name_file_and_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('operatrs = "2"\n')
    with pytest.raises(ConfigError, match=r"bad\.toml: field 'operatrs'"):
        read_sweep_file(bad)
    worse = tmp_path / "worse.yaml"
    worse.write_text("set:\n  reference.alhpa: [1, 2]\n")
    with pytest.raises(ConfigError, match=r"worse\.yaml: field 'reference\.alhpa'"):
        build_spec(SweepArgs(), read_sweep_file(worse), str(worse))


def test_eq15_failing_point_is_marked_refused_or_forced() -> None:
    spec = build_spec(
        SweepArgs(sets=("reference.c_phi=0.3,3",), operators="1,2", conditions="a1,a2")
    )  # corridor: D = 0.35 m, C_phi must exceed 0.305 at psi = 40 deg
    plan = make_plan(spec, "--set")
    assert len(plan.trials) == 2 * 2 * 2
    low = [t for t in plan.trials if dict(t.params)["reference.c_phi"] == 0.3]
    high = [t for t in plan.trials if dict(t.params)["reference.c_phi"] == 3.0]
    assert {t.status for t in low} == {"refused"}
    assert all("Eq. (15) fails" in t.reason and "ψ = 40 deg" in t.reason for t in low)
    assert {(t.status, t.reason) for t in high} == {("run", "")}
    forced = make_plan(spec, "--set", force=True)
    assert {t.status for t in forced.trials if t.reason} == {"forced"}


def test_impassable_condition_is_marked() -> None:
    # A 0.6 m corridor: a2's Eq. (4) brake at beta = 10 outweighs full sticks at the start
    # (mrc course check says so); at beta = 5 it does not.
    spec = SweepSpec(
        axes=(parse_set("reference.beta=5,10"),),
        operators=("1",),
        conditions=("a1", "a2"),
        courses=(str(ROOT / "docs" / "courses" / "corridor-060.yaml"),),
    )
    plan = make_plan(spec, "--set")
    by = {(dict(t.params)["reference.beta"], t.condition): t for t in plan.trials}
    assert by[(10.0, "a2")].status == "refused"
    assert by[(10.0, "a2")].reason.startswith("passability: a2: refused, cannot move")
    assert by[(10.0, "a1")].status == "run"
    assert by[(5.0, "a2")].status == "run"
    assert {t.course for t in plan.trials} == {"corridor-060"}


def test_missing_course_is_refused_before_running(tmp_path: Path) -> None:
    spec = SweepSpec(courses=(str(tmp_path / "nowhere.yaml"),), operators=("1",))
    with pytest.raises(CourseError, match="nowhere"):
        make_plan(spec, "--set")
