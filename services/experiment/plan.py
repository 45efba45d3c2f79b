"""The plan of a study: operators × conditions, the order of conditions counterbalanced.

Orders come from a Williams design (a Latin square balanced for first-order carry-over when
the number of conditions is even): operator i takes row i mod n. Trials run in rounds, side
by side on separate robot ids through one set of services: by default round j holds every
operator's j-th condition, as a study with people runs; `side_by_side` regroups the trials,
in order of position, into rounds of that many robots. A synthetic operator or a script
carries nothing from one trial to the next and every robot of a batch has its own state and
seeds, so the grouping changes no trial's result (a test checks it), only the wall time:
a lockstep tick costs a round trip whatever the number of robots it carries.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from schemas.config import Config
from schemas.errors import ConfigError
from schemas.messages import CONDITIONS, Condition
from services.trial import TrialSpec


def williams_orders(n: int) -> list[list[int]]:
    """n rows of a Williams design over 0..n-1 (for odd n, the square and its mirror)."""
    if n < 1:
        raise ValueError("need at least one condition")
    first = [0]
    lo, hi = 1, n - 1
    for i in range(1, n):
        if i % 2 == 1:
            first.append(lo)
            lo += 1
        else:
            first.append(hi)
            hi -= 1
    rows = [[(c + r) % n for c in first] for r in range(n)]
    if n % 2 == 1:
        rows += [list(reversed(row)) for row in rows]
    return rows


def parse_conditions(text: str) -> list[Condition]:
    """'a1,a2,a3' -> the conditions, refusing unknown or repeated ones."""
    out: list[Condition] = []
    for part in (p.strip() for p in text.split(",")):
        if part not in CONDITIONS:
            raise ConfigError(
                "--conditions", part, f"unknown condition (use {', '.join(CONDITIONS)})"
            )
        if part in out:
            raise ConfigError("--conditions", part, "condition repeated")
        out.append(part)
    if not out:
        raise ConfigError("--conditions", "<empty>", "no condition given")
    return out


def parse_operators(text: str) -> list[str]:
    """'10' -> profiles 1..10; '1,4,7' -> those; 'script:FILE[,script:FILE2]' -> scripts."""
    text = text.strip()
    if text.isdigit():
        n = int(text)
        if not 1 <= n <= 10:
            raise ConfigError("--operators", text, "give 1 to 10 synthetic operators")
        return [str(i) for i in range(1, n + 1)]
    out = []
    for part in (p.strip() for p in text.split(",")):
        if part.startswith("script:") and len(part) > len("script:"):
            out.append(part)
        elif part.isdigit() and 1 <= int(part) <= 10:
            out.append(str(int(part)))
        else:
            raise ConfigError("--operators", part, "not a profile 1-10 or script:FILE")
    if len(set(out)) != len(out):
        raise ConfigError("--operators", text, "operator repeated")
    return out


def operator_label(operator: str) -> str:
    """A key-expression-safe short name: 'op03' or the script file's stem."""
    if operator.isdigit():
        return f"op{int(operator):02d}"
    stem = operator.split(":", 1)[1].rsplit("/", 1)[-1].rsplit(".", 1)[0]
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in stem)
    return f"script-{safe or 'x'}"


@dataclass(frozen=True)
class Plan:
    """Rounds of trials; each round runs side by side through one set of services."""

    rounds: list[list[TrialSpec]]
    position: dict[str, int]  # run id -> 1-based place in its operator's order

    @property
    def trials(self) -> list[TrialSpec]:
        return [t for r in self.rounds for t in r]


def make_plan(
    operators: Sequence[str],
    conditions: Sequence[Condition],
    course_name: str,
    course_text: str,
    seed: int,
    cfg: Config,
    side_by_side: int | None = None,
) -> Plan:
    """The trials of operators × conditions, in rounds (see the module's doc)."""
    if side_by_side is not None and side_by_side < 1:
        raise ConfigError("--side-by-side", str(side_by_side), "give at least 1 robot per round")
    orders = williams_orders(len(conditions))
    rounds: list[list[TrialSpec]] = [[] for _ in conditions]
    position: dict[str, int] = {}
    for i, op in enumerate(operators):
        order = orders[i % len(orders)]
        for j, ci in enumerate(order):
            cond = conditions[ci]
            run_id = f"{operator_label(op)}-{cond}-s{seed}"
            position[run_id] = j + 1
            rounds[j].append(
                TrialSpec(
                    run_id=run_id,
                    robot=run_id,
                    operator=op,
                    condition=cond,
                    course_name=course_name,
                    course_text=course_text,
                    seed=seed,
                    body_radius=cfg.robot.body_radius,
                )
            )
    if side_by_side is not None:
        flat = [t for r in rounds for t in r]
        rounds = [flat[i : i + side_by_side] for i in range(0, len(flat), side_by_side)]
    return Plan(rounds=[r for r in rounds if r], position=position)
