"""A person's trials end to end: `mrc experiment --operators participant:P01 --realtime`
runs the real services, and a scripted browser "participant" at the console page presses
Start on each trial's ready screen and holds ArrowUp to the goal line. Each trial is an
MCAP like a synthetic one; Table 2 and `mrc report` list the person, practice left out."""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest

from services.ports import free_port
from tests.support.browser import chromium, need_browser
from tests.support.procs import MRC, RT_PRIORITY, Proc, mrc, wait_until
from tests.support.trials import SHORT_COURSE

pytestmark = pytest.mark.slow

SHOTS = Path(__file__).resolve().parents[2] / "docs"
# The short course, with time for a person to reach the goal from rest at a4's pace.
COURSE = SHORT_COURSE.replace("time_limit: 3.5", "time_limit: 30.0")


def js(driver: Any, expr: str) -> Any:
    return driver.execute_script(f"return {expr};")


def state(driver: Any) -> dict[str, Any]:
    return js(driver, "window.mrcConsole.state") or {}


def drive_one_trial(d: Any, study: Proc, practice: bool, shot: Path | None) -> str:
    """Wait for the ready screen, press Start, hold ArrowUp until the run ends; its id."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    def ready() -> bool:
        assert study.alive(), "\n".join(study.lines("err")[-30:])
        r = state(d).get("ready")
        return bool(r) and r["practice"] == practice

    wait_until(ready, 120, "the ready screen", poll=0.05)
    announced = state(d)["ready"]
    assert d.find_element("id", "ready").is_displayed()
    title = d.find_element("id", "ready-title").text
    assert title == ("Practice trial" if practice else "Next trial")
    if not practice:
        # The ready screen says how the practice trial went.
        def told() -> bool:
            el = d.find_element("id", "ready-previous")
            return bool(el.is_displayed()) and el.text.startswith("Practice trial: goal reached")

        wait_until(told, 30, "the practice trial's outcome on the ready screen", poll=0.05)
    if shot is not None:
        d.save_screenshot(str(shot))
    if practice:
        d.find_element("id", "start-btn").click()
    else:
        ActionChains(d).send_keys(Keys.ENTER).perform()  # Enter starts it too
    run_id = announced["id"]

    def running() -> bool:
        run = state(d).get("run")
        return bool(run) and run["id"] == run_id and run["state"] == "running"

    wait_until(running, 60, f"{run_id} to start", poll=0.05)
    assert not d.find_element("id", "ready").is_displayed()
    ActionChains(d).key_down(Keys.ARROW_UP).perform()
    try:
        seen: list[dict[str, Any]] = []

        def ended() -> bool:
            # The end as the page showed it: the page may move on to the next trial's ready
            # screen (run cleared) before the test looks again (a WebDriver call under load
            # takes longer than the gap between a trial's end and the next announcement).
            assert study.alive(), "\n".join(study.lines("err")[-30:])
            # Once the next trial is announced, the ended one is the ready screen's `previous`.
            st = state(d)
            for run in (st.get("run"), st.get("previous")):
                if bool(run) and run["id"] == run_id and run["state"] != "running":
                    seen.append(run)
            return bool(seen)

        wait_until(ended, 120, f"{run_id} to end", poll=0.05)
    finally:
        ActionChains(d).key_up(Keys.ARROW_UP).perform()
    run = seen[0]
    assert run["state"] == "goal", run
    assert run["control_time"] > 0
    return str(run_id)


def test_a_scripted_participant_drives_their_trials(tmp_path: Path) -> None:
    need_browser()
    assert COURSE != SHORT_COURSE
    course = tmp_path / "short.yaml"
    course.write_text(COURSE, encoding="utf-8")
    out = tmp_path / "people"
    port = free_port()
    study = mrc(
        "experiment", "--course", str(course), "--out", str(out), "--realtime",
        "--rt-priority", RT_PRIORITY, "--operators", "participant:P01", "--conditions", "a4",
        "--practice", "1", "--seed", "3", "--console-port", str(port), name="experiment",
    )  # fmt: skip
    try:
        line = study.wait_line(lambda s: "participant P01: open" in s, 120, which="err")
        url = line.split("open ", 1)[1].strip()
        assert url == f"http://127.0.0.1:{port}/"
        with chromium() as d:
            d.get(url)
            wait_until(lambda: bool(js(d, "window.mrcConsole.open")), 30, "the page")
            practice_id = drive_one_trial(d, study, True, None)
            shot = tmp_path / "ready.png"
            trial_id = drive_one_trial(d, study, False, shot)
            if SHOTS.is_dir():
                shutil.copyfile(shot, SHOTS / "console-ready.png")
        assert practice_id == "P01-practice1-a4-s3"
        assert trial_id == "P01-a4-s3"
        deadline = time.monotonic() + 120
        while study.alive() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert study.popen.returncode == 0, "\n".join(study.lines("err")[-30:])
    finally:
        study.stop()
    printed = "\n".join(study.lines())
    assert "P01 (person)" in printed  # Table 2 names the person
    # `mrc report`: the person's trial, the practice one only when asked for.
    rows = report(out, "--format", "json")
    assert [r["run_id"] for r in rows] == ["P01-a4-s3"]
    assert rows[0]["kind"] == "people"
    assert rows[0]["operator"] == "participant:P01"
    assert rows[0]["finished"] is True
    assert rows[0]["collision"] is False
    assert rows[0]["tumble"] is False
    both = report(out, "--format", "json", "--practice")
    assert sorted(r["run_id"] for r in both) == ["P01-a4-s3", "P01-practice1-a4-s3"]
    assert [r["practice"] for r in sorted(both, key=lambda r: r["run_id"])] == [False, True]
    done = subprocess.run(
        [MRC, "report", str(out), "--kind", "synthetic"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 1
    assert "no trial is left" in done.stderr


def report(out: Path, *args: str) -> list[dict[str, Any]]:
    done = subprocess.run(
        [MRC, "report", str(out), *args], capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    trials = data["trials"] if isinstance(data, dict) else data
    return list(trials)
