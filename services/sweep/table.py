"""The sweep's table on disk: Parquet (pyarrow) or CSV by the file's suffix, a row per trial.

Rows are dicts; columns are the swept paths, then services.sweep.batch.IDENTITY and
METRICS. A tuple-valued parameter is stored as its JSON text. Writes go to a temporary
file first and replace the table whole, so a killed sweep leaves the last complete table.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from schemas.errors import ConfigError, LogError
from services.sweep.batch import IDENTITY, METRICS, Row
from services.sweep.plan import Key, row_key, row_sort_key

SUFFIXES = (".parquet", ".csv")
# Column types of the fixed columns; parameters take their values' types.
_BOOL = ("collision", "tumble", "slip", "tumble_onset", "finished")
_INT = ("seed", "point", "collisions", "stick_reversals")
_STR = ("course", "operator", "condition", "run_id", "status", "reason", "outcome")


def check_suffix(path: Path) -> None:
    if path.suffix.lower() not in SUFFIXES:
        raise ConfigError("--out", str(path), "the table is a .parquet or a .csv file")


def columns(paths: Sequence[str]) -> list[str]:
    return [*paths, *IDENTITY, *METRICS]


def key_of(row: Row, paths: Sequence[str]) -> Key:
    params = {p: _param(row[p]) for p in paths}
    return row_key(params, str(row["course"]), int(row["seed"]), str(row["operator"]),
                   str(row["condition"]))  # fmt: skip


def sort_rows(rows: Sequence[Row], paths: Sequence[str]) -> list[Row]:
    def k(r: Row) -> tuple[object, ...]:
        params = {p: _param(r[p]) for p in paths}
        return row_sort_key(params, str(r["course"]), int(r["seed"]), str(r["operator"]),
                            str(r["condition"]))  # fmt: skip

    return sorted(rows, key=k)


def _param(v: Any) -> Any:
    """A parameter cell back as a value (JSON text of a tuple as a tuple)."""
    if isinstance(v, str) and v.startswith("["):
        try:
            return tuple(json.loads(v))
        except ValueError:
            return v
    return tuple(v) if isinstance(v, list) else v


def _cell(name: str, v: Any) -> Any:
    return json.dumps(list(v)) if isinstance(v, tuple) else v


def _schema(paths: Sequence[str], rows: Sequence[Row]) -> Any:
    import pyarrow as pa

    def param_type(p: str) -> Any:
        vals = [r[p] for r in rows if r.get(p) is not None]
        if vals and all(isinstance(v, bool) for v in vals):
            return pa.bool_()
        if vals and all(isinstance(v, int) and not isinstance(v, bool) for v in vals):
            return pa.int64()
        if vals and all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals):
            return pa.float64()
        return pa.string()

    def fixed(c: str) -> Any:
        if c in _BOOL:
            return pa.bool_()
        if c in _INT:
            return pa.int64()
        return pa.string() if c in _STR else pa.float64()

    return pa.schema(
        [(p, param_type(p)) for p in paths] + [(c, fixed(c)) for c in (*IDENTITY, *METRICS)]
    )


def write_table(path: Path, rows: Sequence[Row], paths: Sequence[str]) -> None:
    """Write `rows` (in the order given) to `path`, replacing it whole."""
    import pyarrow as pa

    check_suffix(path)
    cols = columns(paths)
    data = [{c: _cell(c, r.get(c)) for c in cols} for r in rows]
    table = pa.Table.from_pylist(data, schema=_schema(paths, data))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        if path.suffix.lower() == ".parquet":
            import pyarrow.parquet as pq

            pq.write_table(table, tmp)
        else:
            import pyarrow.csv as pcsv

            pcsv.write_csv(table, tmp)
        os.replace(tmp, path)
    except OSError as exc:
        raise LogError(str(path), f"cannot write the table: {exc.strerror or exc}") from exc
    finally:
        tmp.unlink(missing_ok=True)


def read_table_rows(path: Path) -> tuple[list[str], list[Row]]:
    """The column names and rows of a sweep table; LogError naming the file if unusable."""
    import pyarrow as pa

    check_suffix(path)
    try:
        if path.suffix.lower() == ".parquet":
            import pyarrow.parquet as pq

            table = pq.read_table(path)
        else:
            import pyarrow.csv as pcsv

            table = pcsv.read_csv(
                path,
                convert_options=pcsv.ConvertOptions(
                    column_types={c: pa.string() for c in _STR},
                    strings_can_be_null=False,
                ),
            )
    except (OSError, pa.ArrowInvalid) as exc:
        raise LogError(str(path), f"cannot read the sweep table: {exc}") from exc
    names = list(table.column_names)
    missing = [c for c in (*IDENTITY, *METRICS) if c not in names]
    if missing:
        raise LogError(str(path), f"not a sweep table: no column {', '.join(missing)}")
    rows = table.to_pylist()
    for r in rows:  # CSV reads an empty string cell as "": a refused row has no outcome
        r["reason"] = r["reason"] or ""
        r["outcome"] = r["outcome"] or None
    return names, rows


def parameter_columns(names: Sequence[str]) -> list[str]:
    """The swept paths of a table: the columns before the fixed ones."""
    fixed = set(IDENTITY) | set(METRICS)
    return [n for n in names if n not in fixed]
