"""The study plan: Williams orders, argument parsing, rounds of trials."""

from __future__ import annotations

import itertools
from collections import Counter

import pytest

from schemas.config import load_config
from schemas.errors import ConfigError
from schemas.messages import CONDITIONS
from schemas.topics import key
from services.experiment.plan import (
    make_plan,
    operator_label,
    parse_conditions,
    parse_operators,
    williams_orders,
)
from tests.support.trials import SHORT_COURSE


def carry_over(rows: list[list[int]]) -> Counter[tuple[int, int]]:
    """How often each condition directly follows each other one."""
    return Counter(pair for row in rows for pair in itertools.pairwise(row))


@pytest.mark.parametrize("n", range(1, 9))
def test_williams_rows_and_columns_are_permutations(n: int) -> None:
    rows = williams_orders(n)
    assert len(rows) == (n if n % 2 == 0 else 2 * n)
    everything = list(range(n))
    for row in rows:
        assert sorted(row) == everything
    # Latin: every position holds each condition equally often (once per square).
    squares = [rows[:n]] if n % 2 == 0 else [rows[:n], rows[n:]]
    for square in squares:
        for col in zip(*square, strict=True):
            assert sorted(col) == everything


@pytest.mark.parametrize("n", [2, 4, 6, 8])
def test_williams_even_is_balanced_for_first_order_carry_over(n: int) -> None:
    pairs = carry_over(williams_orders(n))
    # Each ordered pair of different conditions follows directly exactly once.
    assert pairs == Counter(itertools.permutations(range(n), 2))


@pytest.mark.parametrize("n", [3, 5, 7])
def test_williams_odd_with_its_mirror_is_balanced_twice(n: int) -> None:
    pairs = carry_over(williams_orders(n))
    assert pairs == Counter(dict.fromkeys(itertools.permutations(range(n), 2), 2))


def test_williams_four_conditions_as_published() -> None:
    # The standard 4 x 4 Williams square: first row 0 1 3 2, each next row shifted by one.
    assert williams_orders(4) == [[0, 1, 3, 2], [1, 2, 0, 3], [2, 3, 1, 0], [3, 0, 2, 1]]


def test_williams_needs_a_condition() -> None:
    with pytest.raises(ValueError, match="at least one"):
        williams_orders(0)


def test_parse_conditions() -> None:
    assert parse_conditions("a1,a2,a3,a4") == list(CONDITIONS)
    assert parse_conditions(" a3 , a1") == ["a3", "a1"]


@pytest.mark.parametrize(
    ("text", "part", "why"),
    [
        ("a1,a5", "a5", "unknown condition"),
        ("a1,A2", "A2", "unknown condition"),
        ("a1,a2,a1", "a1", "repeated"),
        ("a1,,a2", "", "unknown condition"),
    ],
)
def test_parse_conditions_names_the_bad_part(text: str, part: str, why: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_conditions(text)
    assert err.value.source == "--conditions"
    assert err.value.field == part
    assert why in err.value.reason


def test_parse_operators() -> None:
    assert parse_operators("10") == [str(i) for i in range(1, 11)]
    assert parse_operators("3") == ["1", "2", "3"]  # a lone number is a count
    assert parse_operators("1,4,7") == ["1", "4", "7"]
    assert parse_operators("07,2") == ["7", "2"]
    assert parse_operators("script:a.csv, 2") == ["script:a.csv", "2"]
    assert parse_operators("participant:P07,participant:p-8") == [
        "participant:P07",
        "participant:p-8",
    ]


@pytest.mark.parametrize(
    ("text", "part", "why"),
    [
        ("0", "0", "1 to 10"),
        ("11", "11", "1 to 10"),
        ("1,x", "x", "profile 1-10, script"),
        ("1,11", "11", "profile 1-10, script"),
        ("2,script:", "script:", "profile 1-10, script"),
        ("4,-1", "-1", "profile 1-10, script"),
        ("participant:", "participant:", "participant id"),
        ("participant:P 7", "participant:P 7", "participant id"),
        ("participant:a/b", "participant:a/b", "participant id"),
        ("1,2,01", "1,2,01", "repeated"),
    ],
)
def test_parse_operators_names_the_bad_part(text: str, part: str, why: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_operators(text)
    assert err.value.source == "--operators"
    assert err.value.field == part
    assert why in err.value.reason


def test_operator_labels_are_key_safe() -> None:
    assert operator_label("3") == "op03"
    assert operator_label("script:runs/my drive.v2.csv") == "script-my_drive_v2"
    assert operator_label("participant:P07") == "P07"
    for op in ("10", "script:/tmp/a b/c*d.json", "script:x/"):
        key("run", f"{operator_label(op)}-a1-s1")  # raises if not a valid chunk


@pytest.mark.parametrize(("n_ops", "conds"), [(10, "a1,a2,a3,a4"), (5, "a1,a2,a3"), (2, "a2")])
def test_make_plan_rounds_hold_each_operator_once(n_ops: int, conds: str) -> None:
    cfg = load_config(None)
    ops = parse_operators(str(n_ops))
    conditions = parse_conditions(conds)
    plan = make_plan(ops, conditions, "short", SHORT_COURSE, 3, cfg)
    orders = williams_orders(len(conditions))
    assert len(plan.rounds) == len(conditions)
    for j, rnd in enumerate(plan.rounds):
        assert sorted(t.operator for t in rnd) == sorted(ops)
        for i, t in enumerate(rnd):
            # Operator i takes row i mod (number of rows) of the Williams design.
            assert t.operator == ops[i]
            assert t.condition == conditions[orders[i % len(orders)][j]]
    # Every operator meets every condition exactly once over the rounds.
    trials = plan.trials
    assert len(trials) == n_ops * len(conditions)
    assert Counter((t.operator, t.condition) for t in trials) == Counter(
        itertools.product(ops, conditions)
    )
    # Robot ids: unique (trials of a round run side by side), valid key chunks, = run ids.
    assert len({t.robot for t in trials}) == len(trials)
    for t in trials:
        assert t.robot == t.run_id
        assert t.run_id == f"{operator_label(t.operator)}-{t.condition}-s3"
        key("run", t.robot)
        assert (t.seed, t.course_name, t.course_text) == (3, "short", SHORT_COURSE)
        assert t.body_radius == cfg.robot.body_radius


def test_make_plan_balances_carry_over_across_operators() -> None:
    cfg = load_config(None)
    conditions = parse_conditions("a1,a2,a3,a4")
    ops = parse_operators("8")
    plan = make_plan(ops, conditions, "short", SHORT_COURSE, 1, cfg)
    sequences = [
        [next(t.condition for t in r if t.operator == op) for r in plan.rounds] for op in ops
    ]
    pairs = Counter(p for s in sequences for p in itertools.pairwise(s))
    # 8 operators = the 4 x 4 square twice: each ordered pair follows directly twice.
    assert pairs == Counter(dict.fromkeys(itertools.permutations(conditions, 2), 2))
    # And each condition is in each round equally often.
    for rnd in plan.rounds:
        assert Counter(t.condition for t in rnd) == Counter(dict.fromkeys(conditions, 2))


@pytest.mark.parametrize("n", [1, 3, 40, 100])
def test_side_by_side_regroups_the_same_trials_in_order_of_position(n: int) -> None:
    cfg = load_config(None)
    ops = parse_operators("10")
    conditions = parse_conditions("a1,a2,a3,a4")
    by_position = make_plan(ops, conditions, "short", SHORT_COURSE, 1, cfg)
    plan = make_plan(ops, conditions, "short", SHORT_COURSE, 1, cfg, side_by_side=n)
    assert [len(r) for r in plan.rounds] == [min(n, 40 - i) for i in range(0, 40, n)]
    # The same trials, in the same order: round by round of the Williams design.
    assert plan.trials == by_position.trials
    # Each trial keeps its place in its operator's order.
    for j, rnd in enumerate(by_position.rounds):
        for t in rnd:
            assert plan.position[t.run_id] == by_position.position[t.run_id] == j + 1


def test_side_by_side_refuses_empty_rounds() -> None:
    with pytest.raises(ConfigError, match="--side-by-side"):
        make_plan(["1"], ["a1"], "short", SHORT_COURSE, 1, load_config(None), side_by_side=0)


def test_a_participant_takes_the_order_of_their_number_one_trial_at_a_time() -> None:
    """P07 takes Williams row 7 (index 6 mod 4 = 2) whatever their place in the list, drives
    every trial on a robot of their id, one per round after the synthetic operators', and
    their practice trials come first, marked, in their order of conditions."""
    cfg = load_config(None)
    conds = parse_conditions("a1,a2,a3,a4")
    ops = parse_operators("1,participant:P07,2")
    plan = make_plan(ops, conds, "short", SHORT_COURSE, 3, cfg, side_by_side=2, practice=2)
    orders = williams_orders(4)
    people = [r for r in plan.rounds if any(t.operator == "participant:P07" for t in r)]
    assert all(len(r) == 1 for r in people)
    synthetic = [t for r in plan.rounds for t in r if not t.operator.startswith("participant")]
    assert len(synthetic) == 8
    assert plan.rounds[-len(people) :] == people  # after the synthetic rounds
    trials = [r[0] for r in people]
    assert [t.practice for t in trials] == [True, True, False, False, False, False]
    assert {t.robot for t in trials} == {"P07"}
    row = [conds[c] for c in orders[(7 - 1) % 4]]
    assert [t.condition for t in trials[2:]] == row
    assert [t.condition for t in trials[:2]] == row[:2]
    assert [t.run_id for t in trials[:2]] == [f"P07-practice{k}-{row[k - 1]}-s3" for k in (1, 2)]
    assert [plan.position[t.run_id] for t in trials[2:]] == [1, 2, 3, 4]
    with pytest.raises(ConfigError, match="practice"):
        make_plan(ops, conds, "short", SHORT_COURSE, 3, cfg, practice=-1)
