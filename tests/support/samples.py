"""One valid instance of every wire message, for round-trip and schema tests."""

from __future__ import annotations

from schemas import messages as m

SAMPLES: dict[str, m.Message] = {
    "stick": m.StickInput(seq=0, t=0.01, left=-1.0, right=0.5, deadman=True, source="script"),
    "motor": m.MotorCommand(seq=3, t=0.003, torque_l=0.2, torque_r=-0.1, estop=False),
    "encoders": m.EncoderReading(seq=7, t=0.007, count_l=-120, count_r=4500),
    "ir": m.IrScan(
        seq=1, t=0.0165, ranges=[0.12, None, 0.04, None], angles=[0.87, 0.35, -0.35, -0.87]
    ),
    "reference": m.ReferenceState(
        seq=2,
        t=0.02,
        u_l=8.0,
        u_r=8.0,
        v=0.5,
        omega=0.1,
        v_dot=2.0,
        omega_dot=-0.3,
        mass=6.1,
        steer=0.4,
        brake=13.2,
        governor=0.0,
        d_l=0.2,
        d_r=None,
        wheel_l=16.0,
        wheel_r=17.5,
        avoidance=True,
        tumble_limit=True,
        condition="a3",
    ),
    "odom": m.Odometry(seq=0, t=0.0, x=1.0, y=-0.5, phi=0.3, v=0.4, omega=0.0),
    "truth": m.TruthState(
        seq=9,
        t=0.045,
        x=1.0,
        y=0.1,
        phi=0.05,
        v=0.8,
        omega=0.2,
        accel=1.1,
        lat_accel=0.16,
        tilt=0.0,
        slide=0.0,
        toppled=False,
        contact=False,
        clearance=0.12,
        peak_accel=1.3,
        min_clearance=0.11,
    ),
    "safety": m.SafetyEvent(seq=0, t=3.2, kind="collision", phase="start", detail="wall 2"),
    "run": m.RunEvent(
        seq=0,
        t=0.0,
        run_id="op3-a2",
        operator="3",
        condition="a2",
        course="corridor",
        seed=7,
        kind="start",
    ),
    "recording": m.RecordingEvent(
        seq=1, t=2.5, kind="closed", path="/data/runs/op3-a2.mcap", run_id="op3-a2"
    ),
    "clock": m.ClockTick(seq=5, t=0.005, tick=5, dt=0.001),
    "done": m.TickDone(seq=5, t=0.005, tick=5, service="controller"),
}


def run_event(run_id: str, kind: m.RunKind, seq: int = 0, t: float = 0.0) -> m.RunEvent:
    """A `run` event of operator 1, a3, on the corridor (the sample's other fields)."""
    return m.RunEvent(
        seq=seq,
        t=t,
        run_id=run_id,
        operator="1",
        condition="a3",
        course="corridor",
        seed=1,
        kind=kind,
    )


def truth(seq: int, t: float, x: float = 0.0) -> m.TruthState:
    """The truth sample at `seq`, `t` and `x`."""
    return SAMPLES["truth"].model_copy(update={"seq": seq, "t": t, "x": x})  # type: ignore[return-value]
