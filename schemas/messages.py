"""Wire messages of mrc (DESIGN.md §3): pydantic models, SI units, `seq` and `t` on each."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

Finite = Annotated[float, Field(allow_inf_nan=False)]
Stick = Annotated[float, Field(ge=-1.0, le=1.0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
# Encoder counts as a driver's 64-bit counter holds them (and numpy can carry).
Count = Annotated[int, Field(ge=-(2**63), le=2**63 - 1)]
Condition = Literal["a1", "a2", "a3", "a4"]
CONDITIONS: tuple[Condition, ...] = ("a1", "a2", "a3", "a4")


class Message(BaseModel):
    """Base of every wire message.

    `seq` counts this publisher's messages on this topic from 0; `t` is run time in s
    (simulated time in lockstep, monotonic time since the run began in real time).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    seq: Annotated[int, Field(ge=0)]
    t: Finite


class StickInput(Message):
    """Stick deflections of the operator: `left` drives u_l, `right` drives u_r (unitless, [-1, 1]).

    `deadman` is true while the operator holds the enable button; when false the controller
    treats the sticks as zero. `source` names the reader (gamepad, keyboard, script, operator).
    """

    left: Stick
    right: Stick
    deadman: bool = True
    source: str = ""


class MotorCommand(Message):
    """Wheel torques from the servo, N·m at the wheel (after the gear). `estop` forces braking."""

    torque_l: Finite
    torque_r: Finite
    estop: bool = False


class EncoderReading(Message):
    """Accumulated quadrature counts of the left and right wheel encoders (counts, signed).

    torque_l, torque_r: the torque (N·m at the wheel) the driver applied over the period
    that ended at these counts, after its limits, watchdog brake or e-stop — what the servo's
    observer must assume, since a command may have arrived late or been overridden. Null
    when the driver cannot tell.
    """

    count_l: Count
    count_r: Count
    torque_l: Finite | None = None
    torque_r: Finite | None = None


class IrScan(Message):
    """IR ranges: `ranges[i]` in m along `angles[i]` (rad, robot frame, 0 = ahead, CCW +).

    A null range means nothing within the sensor's range.
    """

    ranges: list[NonNeg | None]
    angles: list[Finite]

    @model_validator(mode="after")
    def _same_length(self) -> IrScan:
        if len(self.ranges) != len(self.angles):
            raise ValueError(
                f"ranges has {len(self.ranges)} entries but angles has {len(self.angles)}"
            )
        return self


class ReferenceState(Message):
    """State and terms of the reference model (Eq. 3-5, 16-20 and a4's governor).

    u_l, u_r: stick forces (N); v (m/s), omega (rad/s), v_dot (m/s²), omega_dot (rad/s²);
    mass: M(t) (kg); steer: net steering torque of Eq. (3) (N·m); brake: net braking force of
    Eq. (4) (N, >= 0, opposing travel); governor: a4's speed-limiting force (N, else 0);
    d_l, d_r: nearest active left/right sensor distance used (m, null when none sees anything);
    wheel_l, wheel_r: wheel speed references θ̇_ld, θ̇_rd (rad/s).
    """

    u_l: Finite
    u_r: Finite
    v: Finite
    omega: Finite
    v_dot: Finite
    omega_dot: Finite
    mass: Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
    steer: Finite
    brake: Finite
    governor: Finite = 0.0
    d_l: NonNeg | None = None
    d_r: NonNeg | None = None
    wheel_l: Finite
    wheel_r: Finite
    avoidance: bool
    tumble_limit: bool
    condition: Condition


class Odometry(Message):
    """Pose from the encoders: x, y (m), phi (rad), v (m/s), omega (rad/s)."""

    x: Finite
    y: Finite
    phi: Finite
    v: Finite
    omega: Finite


class TruthState(Message):
    """Ground truth of the simulation (never used by the controller).

    x, y (m), phi (rad), v (m/s), omega (rad/s); accel: longitudinal acceleration (m/s²);
    lat_accel: lateral acceleration (m/s²); tilt: object tilt θ (rad, signed, + = backwards);
    slide: object displacement on the plate (m); toppled: object has fallen; contact: the
    robot's outline (body, or a wheel with footprint body+wheels) touches a wall or obstacle;
    clearance: distance from that outline to the nearest wall (m, <= 0 in contact).
    `peak_accel` (m/s², max of the acceleration the object feels: sqrt(accel² + lat_accel²),
    or |accel| with object.planar off) and `min_clearance` (m) cover every physics step since
    the previous truth message, so nothing between messages is missed.
    """

    x: Finite
    y: Finite
    phi: Finite
    v: Finite
    omega: Finite
    accel: Finite
    lat_accel: Finite
    tilt: Finite
    slide: Finite
    toppled: bool
    contact: bool
    clearance: Finite
    # Aggregates over the physics steps since the previous truth message, so that nothing
    # between two samples is missed: peak |accel| (m/s²), least clearance (m), any sliding.
    peak_accel: NonNeg = 0.0
    min_clearance: Finite | None = None
    sliding: bool = False


SafetyKind = Literal[
    "collision", "tumble_onset", "toppled", "slip", "stale", "service_lost", "estop"
]


class SafetyEvent(Message):
    """An occurrence seen by the safety monitor: `phase` start / end (or instant), with detail."""

    kind: SafetyKind
    phase: Literal["start", "end", "instant"] = "instant"
    detail: str = ""
    value: Finite | None = None


RunKind = Literal["ready", "go", "start", "goal", "abort", "timeout", "end"]
# The kinds that end a run (a trial's services stop acting on it).
RUN_ENDS: frozenset[str] = frozenset({"goal", "abort", "timeout", "end"})


class RunEvent(Message):
    """Run lifecycle: start, goal (line crossed), abort, timeout, end (the experiment driver
    and the simulator). A person's trial is announced first: `ready` (driver: this trial is
    next, the console shows its ready screen) and `go` (console: the participant pressed
    Start); `abort` also comes from the console's abort button. `practice`: a trial that is
    logged but left out of Table 2 and Fig. 10."""

    run_id: str
    operator: str
    condition: Condition
    course: str
    seed: int
    kind: RunKind
    detail: str = ""
    practice: bool = False
    # On `start` only, so that a log is self-contained: the course file's text, the whole
    # configuration as JSON, and the software version that ran the trial.
    course_text: str = ""
    config_json: str = ""
    software: str = ""


class RecordingEvent(Message):
    """The recorder opened or closed a log file. `run_id` is the trial's (empty for a rolling
    file of messages outside any trial); `path` is absolute on the recorder's machine;
    `detail` says why (for a close: counts and the reason)."""

    kind: Literal["opened", "closed"]
    path: str
    run_id: str = ""
    detail: str = ""


class ClockTick(Message):
    """Lockstep clock: tick `tick` begins at simulated time `t` (s); `dt` is the tick length (s)."""

    tick: Annotated[int, Field(ge=0)]
    dt: Annotated[float, Field(gt=0.0, allow_inf_nan=False)]


class TickDone(Message):
    """Lockstep acknowledgement: `service` has finished tick `tick`."""

    tick: Annotated[int, Field(ge=0)]
    service: str
