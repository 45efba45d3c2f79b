"""The recorder's fast mcap path on the oldest mcap pyproject allows, not only the installed one."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from packaging.version import Version

from tests.unit.test_fast_mcap import REPO, oldest_allowed

pytestmark = pytest.mark.slow

# Run with that version first on sys.path: the byte comparison of tests/unit/test_fast_mcap.py,
# and a LogWriter file (flush() is what sets the lower bound) read back by log_info.
_CHECK = """
import io, json, sys
from pathlib import Path
import mcap
from mcap.writer import Writer
from services.recorder.fast_mcap import FastWriter
from services.recorder.info import log_info
from services.recorder.writer import LogWriter
from tests.unit.test_fast_mcap import _file, _messages

messages = _messages()
log = LogWriter(Path(sys.argv[1]))
cid = log.json_channel("mrc/r1/stick", "S", b"{}")
for i in range(10):
    log.message(cid, 1000 + i, b"{}", 1000 + i, i)
    log.flush()
log.close()
print(json.dumps({
    "version": mcap.__version__,
    "module": mcap.__file__,
    "fast": FastWriter(io.BytesIO()).fast,
    "same": _file(FastWriter, messages) == _file(Writer, messages),
    "log_messages": log_info(Path(sys.argv[1])).messages,
}))
"""


def test_the_oldest_allowed_mcap_writes_the_same_bytes_on_the_fast_path(tmp_path: Path) -> None:
    low = oldest_allowed()
    lib = tmp_path / "lib"
    pip = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            "--no-deps",
            "--only-binary=:all:",
            "--target",
            str(lib),
            f"mcap=={low}",
        ],
        capture_output=True,
        text=True,
        timeout=180,
        check=False,
    )
    if pip.returncode != 0:
        pytest.fail(f"could not install mcap=={low} from PyPI (needs network):\n{pip.stderr}")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(lib), str(REPO)])}
    run = subprocess.run(
        [sys.executable, "-c", _CHECK, str(tmp_path / "t.mcap")],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        env=env,
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr
    got = json.loads(run.stdout.splitlines()[-1])
    assert Version(got["version"]) == Version(low), got
    assert Path(got["module"]).is_relative_to(lib), got
    assert got["fast"], got
    assert got["same"], got
    assert got["log_messages"] == 10, got
