"""Compose's `${VAR}` interpolation (pure); read_env_file and compose_variables read .env files."""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from schemas.errors import ConfigError

VARIABLE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def interpolate(text: str, variables: Mapping[str, str], source: str, where: str) -> str:
    """Compose interpolation: `$$`, `$VAR`, `${VAR}`, `${VAR:-d}`, `${VAR-d}`, `${VAR:?msg}`,
    `${VAR?msg}`, `${VAR:+alt}`, `${VAR+alt}`; defaults may themselves hold `${...}`."""
    out: list[str] = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if c != "$" or i + 1 >= n:
            out.append(c)
            i += 1
            continue
        nxt = text[i + 1]
        if nxt == "$":
            out.append("$")
            i += 2
        elif nxt == "{":
            end = _closing_brace(text, i + 2, source, where)
            out.append(_substitute(text[i + 2 : end], variables, source, where))
            i = end + 1
        elif (m := VARIABLE_NAME.match(text, i + 1)) is not None:
            out.append(variables.get(m.group(0), ""))
            i = m.end()
        else:
            out.append(c)
            i += 1
    return "".join(out)


def _closing_brace(text: str, start: int, source: str, where: str) -> int:
    depth = 1
    for j in range(start, len(text)):
        if text.startswith("${", j):
            depth += 1
        elif text[j] == "}":
            depth -= 1
            if depth == 0:
                return j
    raise ConfigError(source, where, f"unclosed '${{' in {text!r}")


def _substitute(body: str, variables: Mapping[str, str], source: str, where: str) -> str:
    m = VARIABLE_NAME.match(body)
    if m is None:
        raise ConfigError(source, where, f"invalid interpolation '${{{body}}}'")
    name, rest = m.group(0), body[m.end() :]
    value = variables.get(name)
    if not rest:
        return value or ""
    for op in (":-", ":?", ":+", "-", "?", "+"):
        if rest.startswith(op):
            word = rest[len(op) :]
            break
    else:
        raise ConfigError(source, where, f"invalid interpolation '${{{body}}}'")
    unset_or_empty = not value if op.startswith(":") else value is None
    if op.endswith("-"):
        return interpolate(word, variables, source, where) if unset_or_empty else str(value)
    if op.endswith("+"):
        return "" if unset_or_empty else interpolate(word, variables, source, where)
    if unset_or_empty:
        msg = interpolate(word, variables, source, where) or "not set"
        raise ConfigError(source, where, f"required variable {name}: {msg}")
    return str(value)


def interpolate_tree(node: Any, variables: Mapping[str, str], source: str, where: str) -> Any:
    """Every string of parsed YAML interpolated; errors name the key path (`a.b[2]`)."""
    if isinstance(node, str):
        return interpolate(node, variables, source, where)
    if isinstance(node, dict):
        return {
            k: interpolate_tree(v, variables, source, f"{where}.{k}" if where else str(k))
            for k, v in node.items()
        }
    if isinstance(node, list):
        return [interpolate_tree(v, variables, source, f"{where}[{i}]") for i, v in enumerate(node)]
    return node


def data_lines(path: Path) -> list[tuple[int, str, str]]:
    """(line number, stripped line, raw line) of each line of a small text file that is
    neither blank nor a `#` comment; an unreadable file is a ConfigError naming it."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(path), "<file>", f"cannot read: {exc.strerror or exc}") from exc
    return [
        (lineno, raw.strip(), raw)
        for lineno, raw in enumerate(text.splitlines(), 1)
        if raw.strip() and not raw.strip().startswith("#")
    ]


def read_env_file(path: Path) -> dict[str, str]:
    """`KEY=VALUE` lines of a compose `.env` file (comments, blanks, `export ` and quotes ok)."""
    values: dict[str, str] = {}
    for lineno, stripped, raw in data_lines(path):
        line = stripped.removeprefix("export ").strip()
        key, sep, value = line.partition("=")
        key = key.strip()
        if not sep or VARIABLE_NAME.fullmatch(key) is None:
            raise ConfigError(str(path), f"line {lineno}", f"expected KEY=VALUE, got {raw!r}")
        value = value.strip()
        if len(value) >= 2 and value[0] == value[-1] and value[0] in "'\"":
            value = value[1:-1]
        values[key] = value
    return values


def compose_variables(
    path: Path, environ: Mapping[str, str], overrides: Mapping[str, str]
) -> dict[str, str]:
    """Interpolation variables as compose takes them: `.env` beside the file < the
    environment < `overrides` (mrc up's `--env`)."""
    dotenv = path.parent / ".env"
    base = read_env_file(dotenv) if dotenv.is_file() else {}
    return {**base, **environ, **overrides}
