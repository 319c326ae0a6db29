"""Tuning written back: the live parameters into a config file's ``dep:`` section, the file's comments,
order and layout kept (as ``ros2 param dump`` or moteus' ``conf write`` keep a robot's tuning).

Only the values that changed change: each ``dep.<name>:`` line keeps its indentation and trailing comment,
a value that is what the file says stays as the file wrote it; a name the section lacks is added at its end. The result is read back and checked before the file is replaced
(atomically), so a file this cannot edit safely is refused and left as it was.
"""

from __future__ import annotations

import contextlib
import os
import re
import stat
import tempfile
from pathlib import Path

from myod.control import params
from myod.yaml_safe import load_yaml

SECTION = "dep"
# The live parameters kept in dep: (the bounds of the superimposed signal, nudge_max and nudge_rate, are not DEP's).
DEP_PARAMS = tuple(name for name, key in params.CONFIG_KEYS.items() if key.startswith(f"{SECTION}."))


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
            written = _value_of(m.group(2))
            if written is not None and float(written) == float(value):
                continue  # untouched: the file's own notation stays (1.0e-3, an integer tau)
            comment = (m.group(3) or "").lstrip(" \t")
            width = len(m.group(2)) + len(m.group(3) or "") - len(comment)  # where the comment began
            number = _number(value, integer=isinstance(written, int))
            lines[i] = m.group(1) + (number.ljust(max(width, len(number) + 1)) + comment if comment else number) + "\n"
        else:
            at = (keys[-1] + 1) if keys else start + 1
            lines.insert(at, f"{indent}{name}: {_number(value)}\n")
            keys = [k + (k >= at) for k in keys] + [at]
            end += 1
    return "".join(lines)


def _value_of(text: str) -> float | int | None:
    """The number a value's text says in YAML (None for anything else)."""
    try:
        value = load_yaml(text) if text.strip() else None
    except ValueError:
        return None
    return value if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def _number(value: float, integer: bool = False) -> str:
    """``value`` as YAML: as an integer where the file wrote one there and it still is one."""
    if float(value).is_integer():
        return str(int(value)) if integer else f"{float(value):.1f}"
    return repr(float(value))


def dep_values(values: dict[str, float]) -> dict[str, float]:
    """The live parameters that are written into ``dep:`` (of all the daemon reports)."""
    return {name: value for name, value in values.items() if name in DEP_PARAMS}


def write_params(path: str | Path, values: dict[str, float], *, read_before: str | None = None) -> str:
    """Write ``values`` into the config at ``path``; returns the new text. ParamsFileError (one line, the
    file unchanged, no temporary file left) when it cannot be done safely:

    - a symlink is followed on purpose: its target is what gets updated, the link stays a link;
    - the new text goes into a temporary file created exclusively beside the target (never an existing
      file or link), with the target's mode, and replaces it atomically;
    - a read-only file (no write bit) is refused, even for root;
    - ``read_before``: the text the caller read earlier (the TUI, at start); if the file differs now, or
      changes while this writes, it is refused rather than overwriting an edit.
    """
    path = Path(path)
    target = Path(os.path.realpath(path))
    try:
        text = target.read_text()
        mode = stat.S_IMODE(target.stat().st_mode)
    except (OSError, UnicodeDecodeError) as exc:
        raise ParamsFileError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
    if read_before is not None and text != read_before:
        raise ParamsFileError(f"{path}: changed on disk since it was read; not overwritten")
    if not mode & 0o222:
        raise ParamsFileError(f"{path}: is read-only (mode {mode:04o}); not written")
    values = dep_values(values)
    new = with_params(text, values)
    try:
        written = (load_yaml(new) or {}).get(SECTION) or {}
    except (ValueError, AttributeError) as exc:
        raise ParamsFileError(f"{path}: cannot be edited safely ({str(exc).splitlines()[0]}); unchanged") from None
    wrong = {n: v for n, v in values.items() if not isinstance(written, dict) or written.get(n) != float(v)}
    if wrong:
        raise ParamsFileError(f"{path}: could not write {sorted(wrong)} safely; the file is unchanged")
    temporary = None
    try:
        fd, temporary = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
        with os.fdopen(fd, "w") as out:
            os.fchmod(out.fileno(), mode)
            out.write(new)
            out.flush()
            os.fsync(out.fileno())
        if target.read_text() != text:
            raise ParamsFileError(f"{path}: changed on disk while it was being written; not overwritten")
        os.replace(temporary, target)
        temporary = None
    except OSError as exc:
        raise ParamsFileError(f"{path}: not written ({exc.strerror or exc}); the file is unchanged") from None
    finally:
        if temporary is not None:
            with contextlib.suppress(OSError):
                os.unlink(temporary)
    return new
