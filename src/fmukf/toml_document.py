"""A TOML document edited in place: key lines for messages, and merges that keep comments.

Human-edited TOML files (the filter spec) are read with :mod:`tomlkit`, which keeps
comments, order and layout. Two things sit on top of it here:

* :class:`KeyLocator` finds the line of a key path (``("states", "rev.phi", "Q")``)
  in the original text, so a message can say ``filter.toml, line 42:
  states."rev.phi".Q: must be ...``;
* :func:`merge_into` writes new values into the parsed document, touching only the
  values that changed, so a load followed by a save reproduces the file byte for
  byte and an edited file keeps its comments.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Callable, Collection, Mapping
from typing import Any

import tomlkit
import tomlkit.exceptions
from tomlkit.items import InlineTable, Table

__all__ = ["KeyLocator", "format_key", "merge_into", "parse_error_message", "same_value",
           "toml_value"]

KeyPath = tuple[str, ...]

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def format_key(path: KeyPath) -> str:
    """A key path as TOML writes it: ``states."rev.phi".Q``."""
    return ".".join(p if _BARE_KEY.match(p) else f'"{p}"' for p in path)


def parse_error_message(exc: tomlkit.exceptions.ParseError) -> str:
    """tomlkit's message without its trailing ``at line L col C`` (reported separately)."""
    msg = str(exc)
    return re.sub(r"\s*at line \d+ col \d+\s*$", "", msg) or msg


class KeyLocator:
    """Finds the line of a key path in TOML text and formats messages with it.

    ``where`` names the text (a file name) in messages; without ``text`` messages
    name the key only.
    """

    def __init__(self, text: str | None, where: str | None):
        self.where = where
        self._lines: dict[KeyPath, int] = {}
        if text:
            self._scan(text)

    def _scan(self, text: str) -> None:
        table: KeyPath = ()
        for lineno, line in enumerate(text.splitlines(), start=1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            if s.startswith("["):
                path = _header_path(s)
                if path is not None:
                    table = path
                    self._lines.setdefault(table, lineno)
                continue
            key = _key_path(s)
            if key is not None:
                self._lines.setdefault(table + key, lineno)

    def line(self, path: KeyPath) -> int | None:
        """Line of ``path``, else of its nearest enclosing table that has one."""
        while path:
            if path in self._lines:
                return self._lines[path]
            path = path[:-1]
        return None

    def at(self, path: KeyPath, message: str) -> str:
        """``"<where>, line N: <key>: <message>"`` (parts omitted where unknown)."""
        key = format_key(path)
        line = self.line(path)
        prefix = self.where or "spec"
        if line is not None:
            prefix += f", line {line}"
        return f"{prefix}: {key}: {message}" if key else f"{prefix}: {message}"


def _walk_single(d) -> KeyPath:
    path = []
    while isinstance(d, dict) and len(d) == 1:
        k, d = next(iter(d.items()))
        path.append(k)
    return tuple(path)


def _header_path(header: str) -> KeyPath | None:
    try:
        parsed = tomllib.loads(header + "\n")
    except tomllib.TOMLDecodeError:
        return None
    return _walk_single(parsed) or None


def _key_path(line: str) -> KeyPath | None:
    if "=" not in line:
        return None
    try:
        parsed = tomllib.loads(line.split("=", 1)[0] + "= 0\n")
    except tomllib.TOMLDecodeError:
        return None
    return _walk_single(parsed) or None


def huge_integer(data, path: KeyPath = ()) -> tuple[KeyPath, int] | None:
    """The first integer in ``data`` (nested tables and lists) beyond what a float holds
    (about 1.8e308), with its key path; ``None`` if there is none."""
    if isinstance(data, int) and not isinstance(data, bool):
        return (path, data) if abs(data) >= 2**1024 else None
    items = data.items() if isinstance(data, Mapping) else (
        ((None, v) for v in data) if isinstance(data, list) else ())
    for key, value in items:
        found = huge_integer(value, path if key is None else path + (key,))
        if found:
            return found
    return None


def same_value(a, b) -> bool:
    """Equal as TOML values: ``true`` is not ``1``."""
    if isinstance(a, bool) or isinstance(b, bool):
        return type(a) is type(b) and a == b
    return a == b


def toml_value(value, path: KeyPath, super_tables: Collection[KeyPath] = ()):
    """``value`` as a tomlkit item: mappings become tables (``None`` entries left out);
    the tables at ``super_tables`` hold only sub-tables and get no header of their own."""
    if isinstance(value, Mapping):
        t = tomlkit.table(is_super_table=path in super_tables)
        for k, v in value.items():
            if v is not None:
                t[k] = toml_value(v, path + (k,), super_tables)
        return t
    return value


def merge_into(container, data: Mapping[str, Any], is_default: Callable[[KeyPath, Any], bool],
               super_tables: Collection[KeyPath] = (), path: KeyPath = ()) -> None:
    """Update a tomlkit container in place to hold ``data``, keeping comments and layout.

    Keys absent from ``data`` or ``None`` there are deleted; changed values are
    replaced; new keys are added unless ``is_default(path, value)`` says the reader
    would assume that value anyway.
    """
    for key in list(container.keys()):
        if key not in data or data[key] is None:
            del container[key]
    for key, value in data.items():
        if value is None:
            continue
        sub = path + (key,)
        if key not in container:
            if not is_default(sub, value):
                container[key] = toml_value(value, sub, super_tables)
            continue
        current = container[key]
        if isinstance(value, Mapping):
            if isinstance(current, (Table, InlineTable)):
                merge_into(current, value, is_default, super_tables, sub)
            else:
                container[key] = toml_value(value, sub, super_tables)
        else:
            plain = current.unwrap() if hasattr(current, "unwrap") else current
            if not same_value(plain, value):
                container[key] = value
