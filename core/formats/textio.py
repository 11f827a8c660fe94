"""Reading text inputs: strict UTF-8 with errors that name file:line, and YAML errors with their line."""

from __future__ import annotations

import os
import re
from pathlib import Path

# C0 controls other than tab, LF, CR, plus DEL: YAML forbids them, and OpenCV's C parser stops at a NUL.
_CONTROL = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]")


def read_text(path: str | os.PathLike, error: type[Exception], what: str, *, controls: bool = True) -> str:
    """The text of `path` (UTF-8, a leading BOM dropped), else `error` naming the file and the bad byte's line.

    `what` describes the expected file for the missing-file message. With `controls`, NUL and other C0 control
    characters are refused too (YAML forbids them; C parsers stop at NUL)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise error(f"{path}: is a folder, expected a {what}") from None
    except OSError as e:
        raise error(f"{path}: cannot be read ({e.strerror or e})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        raise error(f"{path}:{line}: byte 0x{raw[e.start]:02x} is not UTF-8 text; expected a UTF-8 {what}") from None
    text = text.removeprefix("\ufeff")
    if controls:
        m = _CONTROL.search(text)
        if m:
            line = text.count("\n", 0, m.start()) + 1
            raise error(f"{path}:{line}: control character {m.group()!r} in a text {what}")
    return text


def yaml_error_line(e: Exception) -> str:
    """':<line>' of a PyYAML error (problem mark, else context mark, else a reader error's position), or ''."""
    mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
    if mark is not None:
        return f":{mark.line + 1}"
    return ""


def load_yaml(text: str, path: str | os.PathLike, error: type[Exception], loader=None,
              problem: str = "not valid YAML"):
    """PyYAML `safe_load` of `text`; a syntax error, or nesting deep enough to exhaust Python's stack, is `error`
    naming the file and, where PyYAML knows it, the line."""
    import yaml

    try:
        return yaml.load(text, Loader=loader or yaml.SafeLoader)  # noqa: S506 - SafeLoader or a subclass
    except yaml.YAMLError as e:
        raise error(f"{path}{yaml_error_line(e)}: {problem} ({getattr(e, 'problem', None) or e})") from None
    except RecursionError:
        raise error(f"{path}: {problem} (nested too deeply)") from None


def parse_float(tok: str) -> float | None:
    """A decimal number as C's strtod reads one (nan and inf included), or None. Python's float() also takes
    '1_000' and surrounding whitespace, which no ACFR or OpenCV writer produces."""
    if "_" in tok or tok != tok.strip():
        return None
    try:
        return float(tok)
    except ValueError:
        return None
