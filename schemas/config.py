"""Typed configuration of the robot, reference model, plant, sensors, object and timing.

Defaults are Table 1 of the paper and the free parameters chosen in DESIGN.md §4; a file
(TOML or YAML) overrides any subset. Every service gets the same `Config` passed down.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from schemas.errors import ConfigError

G = 9.81  # m/s², gravitational acceleration

Pos = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class RobotParams(_Section):
    """Geometry and nominal dynamics of the robot (Table 1)."""

    inertia: Pos = 0.056  # I, kg m²: reference-model inertia
    mass0: Pos = 5.4  # M0, kg: initial (and a1/a2) mass coefficient of the reference model
    body_radius: Pos = 0.11  # R, m: body circle radius, sensors sit on it
    half_track: Pos = 0.17  # L, m: half the distance between the wheels
    wheel_radius: Pos = 0.029  # R_w, m
    # m: the tyre's width. The wheels sit at ±L, 6 cm outside the body circle.
    wheel_width: Pos = 0.02
    # What can touch a wall: the body circle alone (the paper's R), or also a circle round
    # each tyre (radius hypot(R_w, width/2) = 3.07 cm at ±L): contact, clearance, impacts,
    # the safety monitor and the report all use it; the IR sensors stay at R.
    footprint: Literal["body", "body+wheels"] = "body+wheels"

    @property
    def wheel_circle(self) -> float:
        """m: radius of the circle that holds a tyre seen from above (2 R_w by its width)."""
        return math.hypot(self.wheel_radius, self.wheel_width / 2.0)

    @property
    def half_width(self) -> float:
        """m: how far the outline reaches sideways from the centre (body, or the tyres'
        circles at ±L with the wheels in the footprint: 0.2007 m by default)."""
        if self.footprint == "body+wheels":
            return max(self.body_radius, self.half_track + self.wheel_circle)
        return self.body_radius

    @property
    def side_reach(self) -> float:
        """m: the robot's real half width, to the tyres' outer edge, L + width/2 (0.18 m by
        default; the tyres' circles overstate it by 2 cm), or R without the wheels."""
        if self.footprint == "body+wheels":
            return max(self.body_radius, self.half_track + self.wheel_width / 2.0)
        return self.body_radius


class ReferenceParams(_Section):
    """Reference model: Eq. (3)-(5), (16)-(20) and a4's governor."""

    c_phi: Pos = 3.0  # C_φ, N m s/rad
    c_v: Pos = 10.0  # C_v, N s/m
    alpha: NonNeg = 4.0  # α_i, N m^(5/4): steering gain
    beta: NonNeg = 10.0  # β_i, N m^(1/4): braking gain
    n: Annotated[int, Field(ge=1, le=16)] = 4  # root of the distance
    m: Annotated[int, Field(ge=1, le=8)] = 2  # sensors per quarter (half the active ones)
    # ψ_i, deg from the wheel axis (90 = straight ahead); one per quarter-sensor, m of them.
    # 40 and 70 see nothing on the centreline of a 0.7 m corridor and satisfy Eq. (15).
    sensor_angles_deg: tuple[float, ...] = (40.0, 70.0)
    stick_force: Pos = 8.0  # N of u_l / u_r at full stick: full sticks accelerate 2.96 m/s²
    governor_margin: NonNeg = 0.03  # m: a4 stops at least this short of what it measures
    governor_gain: Pos = 400.0  # N per m/s of speed above a4's limit
    # m: a4 counts what lies ahead within the robot's real half width (`side_reach`) plus
    # this of its line of travel: a passage as wide as the robot plus 2 x 3 cm passes.
    governor_side_margin: NonNeg = 0.03

    @model_validator(mode="after")
    def _angles(self) -> ReferenceParams:
        if len(self.sensor_angles_deg) != self.m:
            raise ValueError(
                f"sensor_angles_deg has {len(self.sensor_angles_deg)} angles but m = {self.m}"
            )
        for psi in self.sensor_angles_deg:
            if not (0.0 < psi < 90.0) or not math.isfinite(psi):
                raise ValueError(f"sensor angle {psi} deg is not in (0, 90)")
        return self


class ObjectParams(_Section):
    """The carried object: a uniform block standing on the top plate (δ = 75° as in the paper)."""

    delta_deg: Annotated[float, Field(gt=0.0, lt=90.0, allow_inf_nan=False)] = 75.0
    edge_to_com: Pos = 0.10  # r, m: tipping edge to centre of mass
    mass: Pos = 0.4  # kg
    mu_static: Pos = 0.6  # μs: μs g = 5.9 m/s² > g cot δ = 2.63, so tipping binds first
    mu_kinetic: Pos = 0.5  # μk while sliding
    # The object feels the whole horizontal acceleration at the plate's centre, (v̇, v ω):
    # the paper's controller limits only v̇ (its Section 3.3 assumption), the world does not.
    # False: the fore-aft acceleration alone, as the paper's analysis assumes.
    planar: bool = True

    @model_validator(mode="after")
    def _friction(self) -> ObjectParams:
        if self.mu_kinetic > self.mu_static:
            raise ValueError("mu_kinetic must not exceed mu_static")
        return self

    @property
    def delta(self) -> float:
        """δ in rad."""
        return math.radians(self.delta_deg)

    @property
    def tip_accel(self) -> float:
        """g cot δ, m/s²: the acceleration at which the object starts to tip (Eq. 18)."""
        return G / math.tan(self.delta)

    @property
    def slip_accel(self) -> float:
        """μs g, m/s²: the acceleration at which the object starts to slide (Eq. 16)."""
        return self.mu_static * G

    @property
    def accel_limit(self) -> float:
        """v̇max = min(μ g, g cot δ), m/s² (Eq. 19)."""
        return min(self.slip_accel, self.tip_accel)


class PlantParams(_Section):
    """The simulated robot: real mass, motors, encoders, physical friction."""

    robot_mass: Pos = 5.0  # kg, without the object; plant mass = robot_mass + object.mass
    inertia: Pos = 0.056  # kg m²
    friction_v: NonNeg = 0.3  # N s/m, physical viscous friction of travel
    friction_phi: NonNeg = 0.01  # N m s/rad, physical viscous friction of rotation
    motor_torque_limit: Pos = 1.2  # N m at the wheel (after the gear): 41 N per wheel
    gear_ratio: Pos = 19.0
    encoder_ppr: Annotated[int, Field(ge=1)] = 500  # pulses per motor revolution (x4 quadrature)
    dt: Pos = 0.001  # s, physics step
    watchdog: Pos = 0.05  # s: a motor command older than this makes the driver brake
    # N m a wheel: the driver's brake when its watchdog fires; 2·0.2/R_w/5.4 kg = 2.55 m/s²,
    # under g cot δ, so a lost controller stops the robot without tipping the object.
    brake_torque: Pos = 0.2

    @property
    def counts_per_rad(self) -> float:
        """Encoder counts per radian of wheel rotation (quadrature, through the gear)."""
        return 4.0 * self.encoder_ppr * self.gear_ratio / (2.0 * math.pi)


class SensorParams(_Section):
    """IR distance sensors of the Sharp GP2Y0A41SK0F kind."""

    range_min: Pos = 0.04  # m: readings below clamp here
    range_max: Pos = 0.30  # m: nothing beyond reads as null
    noise_sd: NonNeg = 0.002  # m, Gaussian noise of a reading
    period: Pos = 0.0165  # s between new values

    @model_validator(mode="after")
    def _range(self) -> SensorParams:
        if self.range_min >= self.range_max:
            raise ValueError("range_min must be below range_max")
        return self


class ServoParams(_Section):
    """Wheel servo: PI on observed wheel speed with feed-forward of the reference acceleration."""

    kp: NonNeg = 0.25  # N m per rad/s of wheel speed error
    ki: NonNeg = 5.0  # N m per rad of integrated wheel speed error
    feedforward: bool = True
    torque_limit: Pos = 1.2  # N m, the servo never commands more
    # rad/s: the wheel-speed observer's poles. Above the PI loop's on travel (26 and 84 rad/s),
    # well below 1 kHz; its speed noise from 500 PPR counts is ~4 % of a count difference's.
    observer_bandwidth: Pos = 150.0


class TimingParams(_Section):
    """Rates and timeouts of the services (real time) and of lockstep."""

    control_period: Pos = 0.001  # s, reference model + servo
    stick_period: Pos = 0.01  # s, stick reader publishes at 100 Hz
    truth_period: Pos = 0.005  # s, simulator's truth messages
    reference_period: Pos = 0.01  # s, controller's reference and odom messages
    stick_timeout: Pos = 0.25  # s: older stick input counts as released
    stale_timeout: Pos = 0.25  # s: the safety monitor's default per-topic timeout
    lease: Pos = 1.0  # s, Zenoh transport lease, bounds how late a hung service is noticed


class Config(_Section):
    """Everything the cores need. Build once, pass down."""

    robot: RobotParams = RobotParams()
    reference: ReferenceParams = ReferenceParams()
    object: ObjectParams = ObjectParams()
    plant: PlantParams = PlantParams()
    sensors: SensorParams = SensorParams()
    servo: ServoParams = ServoParams()
    timing: TimingParams = TimingParams()

    @property
    def plant_mass(self) -> float:
        """Real mass of robot and object, kg."""
        return self.plant.robot_mass + self.object.mass

    @property
    def accel_limit(self) -> float:
        """v̇max of Eq. (19), m/s²."""
        return self.object.accel_limit


def config_from_data(data: Any, source: str) -> Config:
    """Validate parsed data as a Config; errors name `source` and the field."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(
            source, "<root>", f"expected a table of sections, got {type(data).__name__}"
        )
    try:
        return Config.model_validate(data)
    except ValidationError as err:
        first = err.errors(include_url=False)[0]
        field = ".".join(str(p) for p in first["loc"]) or "<root>"
        raise ConfigError(source, field, first["msg"]) from err


def read_table(path: Path) -> Any:
    """Parse a TOML, YAML or JSON file into Python data; errors name the file."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(path), "<file>", f"cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(str(path), "<file>", f"not UTF-8 text: {exc.reason}") from exc
    suffix = path.suffix.lower()
    try:
        if suffix == ".toml":
            return tomllib.loads(text)
        if suffix in (".yaml", ".yml", ".json"):
            return yaml.safe_load(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(path), "<syntax>", str(exc)) from exc
    except (yaml.YAMLError, ValueError, RecursionError) as exc:
        raise ConfigError(str(path), "<syntax>", str(exc).replace("\n", " ")) from exc
    raise ConfigError(str(path), "<file>", f"unknown format '{suffix}' (use .toml, .yaml or .json)")


def load_config(path: str | Path | None) -> Config:
    """The Config of a TOML/YAML file, or the defaults when `path` is None."""
    if path is None:
        return Config()
    p = Path(path)
    return config_from_data(read_table(p), str(p))
