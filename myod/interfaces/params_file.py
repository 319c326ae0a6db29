"""Tuning written back: the live parameters into a config file's ``dep:`` section, the file's comments,
order and layout kept (as ``ros2 param dump`` or moteus' ``conf write`` keep a robot's tuning).

Only the values change: each ``dep.<name>:`` line keeps its indentation and trailing comment; a name
the section lacks is added at its end. The result is read back and checked before the file is replaced
(atomically), so a file this cannot edit safely is refused and left as it was.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from myod.yaml_safe import load_yaml

SECTION = "dep"


class ParamsFileError(ValueError):
    """The file cannot be edited safely; it is unchanged."""


def with_params(text: str, values: dict[str, float]) -> str:
    """``text`` (a config file) with ``dep.<name>: value`` for each of ``values``."""
    lines = text.splitlines(keepends=True)
    start = next((i for i, line in enumerate(lines) if re.match(rf"{SECTION}:\s*(#.*)?$", line.rstrip("\n"))), None)
    if start is None:
        if re.search(rf"^{SECTION}:", text, re.M):
            raise ParamsFileError(f"{SECTION}: is written in flow style ({SECTION}: {{...}}); write it as a block")
        tail = "" if text.endswith("\n") or not text else "\n"
        return text + tail + f"{SECTION}:\n" + "".join(f"  {n}: {_number(v)}\n" for n, v in values.items())
    end = start + 1
    while end < len(lines) and (not lines[end].strip() or lines[end].startswith((" ", "\t", "#"))):
        end += 1
    keys = [i for i in range(start + 1, end) if re.match(r"\s+[A-Za-z_]\w*:", lines[i])]
    indent = re.match(r"\s+", lines[keys[0]]).group(0) if keys else "  "
    for name, value in values.items():
        pattern = re.compile(rf"^({re.escape(indent)}{name}:[ \t]*)([^#\n]*?)([ \t]*#.*)?$")
        found = [i for i in keys if pattern.match(lines[i].rstrip("\n"))]
        if found:
            i = found[0]
            m = pattern.match(lines[i].rstrip("\n"))
            comment = (m.group(3) or "").lstrip(" \t")
            width = len(m.group(2)) + len(m.group(3) or "") - len(comment)  # where the comment began
            number = _number(value)
            lines[i] = m.group(1) + (number.ljust(max(width, len(number) + 1)) + comment if comment else number) + "\n"
        else:
            at = (keys[-1] + 1) if keys else start + 1
            lines.insert(at, f"{indent}{name}: {_number(value)}\n")
            keys = [k + (k >= at) for k in keys] + [at]
            end += 1
    return "".join(lines)


def _number(value: float) -> str:
    return repr(float(value)) if not float(value).is_integer() else f"{float(value):.1f}"


def write_params(path: str | Path, values: dict[str, float]) -> str:
    """Write ``values`` into the config at ``path``; returns the new text. ParamsFileError: unchanged."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ParamsFileError(f"{path}: cannot read ({exc.strerror})") from None
    new = with_params(text, values)
    written = (load_yaml(new) or {}).get(SECTION) or {}
    wrong = {n: v for n, v in values.items() if written.get(n) != float(v)}
    if wrong:
        raise ParamsFileError(f"{path}: could not write {sorted(wrong)} safely; the file is unchanged")
    temporary = path.with_name(f".{path.name}.tmp")
    temporary.write_text(new)
    os.replace(temporary, path)
    return new
