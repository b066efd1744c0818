"""The paper robot's fixture (tests/fixtures/paper-robot.toml) and the configs derived from it.

The fixture is the robot's wiring, shared with the Rust tests; each test's variant (interface,
thermal timing, loop rate, state directory, socket, service name) is the fixture with keys
overridden here, written back as TOML by a small writer that reads its output back before it
writes it (a config the daemon would refuse is never written).
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
FIXTURE = REPO / "tests" / "fixtures" / "paper-robot.toml"

# A TOML document as tomllib returns it.
Doc = dict[str, Any]

# The task every test robot plans for: the paper's (+x, |J_y| <= 1, |J_theta| <= 5, 15 arcs).
PAPER_TASK: Doc = {"objective": "+x", "eps_y": 1, "eps_theta": 5, "l_max": 15}


def paper_robot() -> Doc:
    """The fixture, parsed."""
    with FIXTURE.open("rb") as f:
        return tomllib.load(f)


def merged(base: Mapping[str, Any], overrides: Mapping[str, Any]) -> Doc:
    """base with overrides applied: tables merge key by key, None deletes a key, any other value
    (arrays included) replaces it."""
    out: Doc = dict(base)
    for key, value in overrides.items():
        if value is None:
            out.pop(key, None)
        elif isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merged(out[key], value)
        else:
            out[key] = value
    return out


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else _string(key)


def _string(s: str) -> str:
    # JSON's escapes are all TOML basic-string escapes; DEL is the one control character JSON
    # leaves raw that TOML does not allow.
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


def _value(v: object, where: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"{where}: {v} is not a finite number")
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x, f"{where}[{i}]") for i, x in enumerate(v)) + "]"
    raise TypeError(f"{where}: cannot write a {type(v).__name__} as a TOML value")


def _is_table_array(v: object) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, Mapping) for x in v)


def _table(lines: list[str], path: list[str], table: Mapping[str, Any]) -> None:
    # Plain values first, then sub-tables and arrays of tables (TOML's order).
    for key, v in table.items():
        if not isinstance(v, Mapping) and not _is_table_array(v):
            lines.append(f"{_key(key)} = {_value(v, '.'.join([*path, key]))}")
    for key, v in table.items():
        sub = [*path, key]
        name = ".".join(_key(k) for k in sub)
        if isinstance(v, Mapping):
            lines += ["", f"[{name}]"]
            _table(lines, sub, v)
        elif _is_table_array(v):
            for item in v:
                lines += ["", f"[[{name}]]"]
                _table(lines, sub, item)


def dumps(doc: Mapping[str, Any]) -> str:
    """doc as TOML text; ValueError if it would not read back as the same document."""
    lines: list[str] = []
    _table(lines, [], doc)
    text = "\n".join(lines).lstrip("\n") + "\n"
    if tomllib.loads(text) != doc:
        raise ValueError(f"the TOML written does not read back as the document:\n{text}")
    return text


def write_config(path: Path, doc: Mapping[str, Any], comment: str = "") -> Path:
    """Writes doc to path as TOML (with a leading comment line) and returns path."""
    head = f"# {comment}\n" if comment else ""
    path.write_text(head + dumps(doc))
    return path
