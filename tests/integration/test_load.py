"""Load: a flood publisher at 10x the encoder rate on another robot's encoders while a robot
drives in real time. The controller (which subscribes to every robot's encoders) must keep
its period, and the recorder must lose nothing of the driving robot, or count what it lost."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from schemas.topics import key
from tests.support.faults import check_alive, latest_truth, service_summary
from tests.support.procs import Proc, mrc, start_router, wait_until
from tests.support.trials import collecting, rates, start_realtime, write_course
from tests.support.trials import write_straight_script as script

pytestmark = pytest.mark.slow

FLOOD_RATE = 10_000.0  # Hz: 10x the 1 kHz of a robot's encoders
FLOOD_S = 3.0


def test_flood_on_one_topic_controller_rate_and_recorder_gaps_are_reported(
    tmp_path: Path,
) -> None:
    robot, flood = "load", "flood"
    router, endpoint = start_router()
    logs = tmp_path / "logs"
    procs: dict[str, Proc] = {}
    try:
        with collecting(endpoint, robot) as col:
            procs["recorder"] = mrc(
                "record", "--out", str(logs), "--flush-interval", "0.2", "-e", endpoint,
                name="recorder",
            )  # fmt: skip
            procs["recorder"].wait_line(lambda s: s.startswith("recording"), 30.0)
            course, stick = write_course(tmp_path), script(tmp_path, 0.3, 600.0)
            procs.update(start_realtime(endpoint, robot, course, stick))

            def driving() -> bool:
                check_alive(procs)
                tr = latest_truth(col)
                return tr is not None and tr.v > 0.2

            wait_until(driving, 30.0, "the robot driving", 0.02)
            quiet_from = time.monotonic()
            wait_until(lambda: time.monotonic() > quiet_from + 1.5, 3.0, "a quiet window")
            n = int(FLOOD_RATE * FLOOD_S)
            pub = Proc(
                [sys.executable, "-m", "tests.support.faults", "flood", endpoint,
                 key("encoders", flood), "--rate", str(FLOOD_RATE), "--count", str(n)],
                "flood",
            )  # fmt: skip
            pub.wait_line(lambda s: s.startswith("flooding"), 30.0)
            flood_from = time.monotonic()
            assert pub.popen.wait(60.0) == 0, pub.lines("err")[-5:]
            flood_to = time.monotonic()
            check_alive(procs)
            ours = {n: key(n, robot) for n in ("motor", "encoders")}
            received = col.snapshot()
            quiet = rates(received, ours, quiet_from, quiet_from + 1.5)
            loaded = rates(received, ours, flood_from + 0.2, flood_to)
            ctl = procs["controller"]
            for name in ("stick", "controller", "simulator"):
                p = procs.pop(name)
                assert p.stop(10.0) == 0, f"{name}: {p.lines('err')[-12:]}"
            ticks, misses = service_summary(ctl)
            rec = procs.pop("recorder")
            assert rec.stop(60.0) == 0, rec.lines("err")[-10:]
    finally:
        for p in procs.values():
            p.kill()
        router.stop()
        router.kill()
    files = sorted(logs.glob("*.mcap"))
    assert len(files) == 1, files
    counts: dict[str, int] = {}
    with files[0].open("rb") as f:
        reader = make_reader(f)
        meta = next(dict(m.metadata) for m in reader.iter_metadata() if m.name == "mrc.recorder")
        for _, channel, _ in reader.iter_messages(log_time_order=False):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    gaps = json.loads(meta["gaps"])
    dropped = json.loads(meta["dropped"])
    flood_key = key("encoders", flood)
    got = counts.get(flood_key, 0)
    achieved = n / (flood_to - flood_from)
    print(
        f"\nflood: {n} encoders of robot {flood} in {flood_to - flood_from:.2f} s "
        f"({achieved:.0f} Hz), recorded {got}; encoders / motor {quiet['encoders']:.0f} / "
        f"{quiet['motor']:.0f} Hz quiet, {loaded['encoders']:.0f} / {loaded['motor']:.0f} Hz "
        f"under the flood; controller ticks {ticks}, deadline misses {misses} "
        f"({misses / ticks:.1%}); recorder gaps {gaps or 'none'}, dropped {dropped or 'none'}"
    )
    # The flood was one: at least 5x the robot's own encoder rate.
    assert achieved >= 5 * quiet["encoders"], achieved
    # The controller kept its period under the flood: it steps on its robot's readings (the
    # newest set, so when this busy machine makes it late it skips, never lags), and the
    # flood of another robot's key is filtered before it reaches it. The flood still costs
    # the router, recorder and monitor CPU on the same cores, so the rate under it is reported
    # (printed above) and only held to a floor of 60% of the quiet rate (runs of the full
    # suite here have measured 63-92%); absolute 1 kHz figures and
    # deadline misses are `mrc bench loop`'s job.
    assert loaded["encoders"] >= 0.6 * quiet["encoders"], (quiet, loaded)
    assert loaded["motor"] >= 0.6 * quiet["motor"], (quiet, loaded)
    assert misses <= 0.3 * ticks, (misses, ticks)
    # The recorder lost nothing of the driving robot; of the flood, what it did not record
    # it counted (as gaps or drops).
    ours = {k: v for k, v in {**gaps, **dropped}.items() if k.startswith(f"mrc/{robot}/")}
    assert not ours, ours
    assert got + gaps.get(flood_key, 0) + dropped.get(flood_key, 0) == n
