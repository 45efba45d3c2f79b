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

import re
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


PARTICIPANT = "participant:"
_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,31}")


def participant_id(operator: str) -> str | None:
    """'participant:P07' -> 'P07'; None for a synthetic operator or a script."""
    return operator[len(PARTICIPANT) :] if operator.startswith(PARTICIPANT) else None


def participant_number(pid: str) -> int | None:
    """The number in a participant's id ('P07' -> 7), which picks their order of conditions."""
    digits = re.findall(r"\d+", pid)
    return int(digits[-1]) if digits else None


def parse_operators(text: str) -> list[str]:
    """'10' -> profiles 1..10; '1,4,7' -> those; 'script:FILE[,script:FILE2]' -> scripts;
    'participant:P07[,participant:P08]' -> people at the console."""
    text = text.strip()
    if text.isdigit():
        n = int(text)
        if not 1 <= n <= 10:
            raise ConfigError("--operators", text, "give 1 to 10 synthetic operators")
        return [str(i) for i in range(1, n + 1)]
    out = []
    for part in (p.strip() for p in text.split(",")):
        pid = participant_id(part)
        if part.startswith("script:") and len(part) > len("script:"):
            out.append(part)
        elif pid is not None:
            if not _ID.fullmatch(pid):
                raise ConfigError(
                    "--operators", part, "a participant id is 1-32 letters, digits, '-' or '_'"
                )
            out.append(part)
        elif part.isdigit() and 1 <= int(part) <= 10:
            out.append(str(int(part)))
        else:
            raise ConfigError(
                "--operators", part, "not a profile 1-10, script:FILE or participant:ID"
            )
    if len(set(out)) != len(out):
        raise ConfigError("--operators", text, "operator repeated")
    return out


def operator_label(operator: str) -> str:
    """A key-expression-safe short name: 'op03', the participant's id, or the script file's
    stem."""
    if operator.isdigit():
        return f"op{int(operator):02d}"
    pid = participant_id(operator)
    if pid is not None:
        return pid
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
    practice: int = 0,
) -> Plan:
    """The trials of operators × conditions, in rounds (see the module's doc).

    A participant (a person at the console) takes the order of their number ('P07': row 6),
    drives one trial at a time on a robot of their id, after `practice` practice trials
    (their conditions in their order again, marked, left out of Table 2); their rounds come
    after the synthetic operators'.
    """
    if side_by_side is not None and side_by_side < 1:
        raise ConfigError("--side-by-side", str(side_by_side), "give at least 1 robot per round")
    if practice < 0:
        raise ConfigError("--practice", str(practice), "give 0 or more practice trials")
    orders = williams_orders(len(conditions))
    rounds: list[list[TrialSpec]] = [[] for _ in conditions]
    people: list[list[TrialSpec]] = []
    position: dict[str, int] = {}

    def spec(op: str, cond: Condition, run_id: str, robot: str, drill: bool) -> TrialSpec:
        return TrialSpec(
            run_id=run_id,
            robot=robot,
            operator=op,
            condition=cond,
            course_name=course_name,
            course_text=course_text,
            seed=seed,
            body_radius=cfg.robot.body_radius,
            practice=drill,
        )

    for i, op in enumerate(operators):
        label = operator_label(op)
        pid = participant_id(op)
        number = participant_number(pid) if pid is not None else None
        order = orders[(number - 1 if number else i) % len(orders)]
        if pid is not None:
            for k in range(practice):
                cond = conditions[order[k % len(order)]]
                people.append(
                    [spec(op, cond, f"{label}-practice{k + 1}-{cond}-s{seed}", pid, True)]
                )
        for j, ci in enumerate(order):
            cond = conditions[ci]
            run_id = f"{label}-{cond}-s{seed}"
            position[run_id] = j + 1
            if pid is not None:
                people.append([spec(op, cond, run_id, pid, False)])
            else:
                rounds[j].append(spec(op, cond, run_id, run_id, False))
    if side_by_side is not None:
        flat = [t for r in rounds for t in r]
        rounds = [flat[i : i + side_by_side] for i in range(0, len(flat), side_by_side)]
    return Plan(rounds=[r for r in rounds if r] + people, position=position)
