"""`mrc bench recorder`'s cost per message: the recorder's own path, in process, on valid
payloads (every one written, none rejected)."""

from __future__ import annotations

import math
from pathlib import Path

from mcap.reader import make_reader

from services.bench.recorder import per_message


def test_per_message_cost_runs_the_recorders_path_and_writes_every_message(
    tmp_path: Path,
) -> None:
    handle, validate = per_message(tmp_path, n=500, repeats=2)
    for s in (handle, validate):
        assert s.n == 2
        assert math.isfinite(s.median)
        assert s.median > 0.0
    files = sorted(tmp_path.rglob("*.mcap"))
    assert len(files) == 2  # one rolling file per repeat
    for f in files:
        with f.open("rb") as fh:
            assert sum(1 for _ in make_reader(fh).iter_messages()) == 500
