"""A small TOML 1.0 writer for plain nested data (the standard library only reads TOML).

It writes what :func:`coupling.scene.schema.scene_to_dict` produces: nested ``dict`` with ``str``
keys, and values that are ``bool``, ``int``, ``float``, ``str``, lists of those, lists of lists
(vectors) and lists of dicts. Layout:

* a dict's plain values come first, then each nested dict as a ``[section]`` header;
* lists are inline arrays; dicts inside lists are inline tables, one per line when the list
  holds more than one of them (TOML inline tables must stay on one line);
* ``None`` values are left out (TOML has no null): a missing key means "not set";
* floats are written with :func:`repr`, which round-trips every finite double exactly, and
  ``inf``/``nan`` with TOML's own spellings;
* strings escape every control character (``\\uXXXX``), so they read back to the same text;
  the header comment, where TOML allows no escapes and no control character but the tab,
  shows them as escapes instead (:func:`escape_control_characters`), and lone surrogates (a
  file name that is not UTF-8) the same way, so the file is valid UTF-8 TOML whatever the
  caller puts in its header.

Anything else (numpy scalars, tuples of mixed data, sets ...) raises :class:`TypeError`, so a
caller cannot silently write a value that would read back differently.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_ESCAPES = {
    '"': '\\"',
    "\\": "\\\\",
    "\b": "\\b",
    "\t": "\\t",
    "\n": "\\n",
    "\f": "\\f",
    "\r": "\\r",
}


def escape_control_characters(text: str) -> str:
    """Return ``text`` with control characters (but the tab) and lone surrogates escaped.

    ``\\n``, ``\\r`` and the like as in Python, the others as ``\\xNN`` / ``\\uXXXX``; a
    backslash is kept as it is. The result is one line that TOML accepts in a comment and
    UTF-8 can encode (for showing a file name in a header).

    Parameters
    ----------
    text : str

    Returns
    -------
    str
    """
    out = []
    for ch in text:
        code = ord(ch)
        if ch == "\t" or not (code < 0x20 or code == 0x7F or 0xD800 <= code <= 0xDFFF):
            out.append(ch)
        else:
            out.append(repr(ch)[1:-1])
    return "".join(out)


def _key(name: object) -> str:
    """Return ``name`` as a TOML key: bare when it can be, a quoted string otherwise."""
    if not isinstance(name, str):
        raise TypeError(f"TOML keys must be str, got {type(name).__name__}: {name!r}")
    return name if _BARE_KEY.fullmatch(name) else _string(name)


def _string(text: str) -> str:
    """Return ``text`` as a TOML basic string with the required escapes."""
    out = []
    for ch in text:
        if ch in _ESCAPES:
            out.append(_ESCAPES[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _float(x: float) -> str:
    """Return ``x`` as a TOML float that reads back bit-identical (``-0.0`` included)."""
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    text = repr(float(x))
    if "e" not in text and "." not in text:
        text += ".0"
    return text


def _value(value: object) -> str:
    """Return an inline TOML value for a scalar, list or (inline) dict."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return _float(value)
    if isinstance(value, str):
        return _string(value)
    if isinstance(value, list):
        items = [_value(v) for v in value if v is not None]
        if len(items) > 1 and all(isinstance(v, Mapping) for v in value):
            return "[\n" + "".join(f"    {item},\n" for item in items) + "]"
        return "[" + ", ".join(items) + "]"
    if isinstance(value, Mapping):
        parts = [f"{_key(k)} = {_value(v)}" for k, v in value.items() if v is not None]
        return "{ " + ", ".join(parts) + " }" if parts else "{}"
    raise TypeError(f"cannot write {type(value).__name__} to TOML: {value!r}")


def _table(data: Mapping, prefix: tuple[str, ...], lines: list[str]) -> None:
    """Append the lines of table ``data`` (at dotted path ``prefix``) to ``lines``."""
    subtables = []
    for name, value in data.items():
        if value is None:
            continue
        if isinstance(value, Mapping):
            subtables.append((name, value))
        else:
            lines.append(f"{_key(name)} = {_value(value)}")
    for name, value in subtables:
        path = (*prefix, name)
        lines.append("")
        lines.append("[" + ".".join(_key(p) for p in path) + "]")
        _table(value, path, lines)


def dumps_toml(data: Mapping, header: str = "") -> str:
    """Serialise nested plain data to TOML text.

    Parameters
    ----------
    data : Mapping
        Top-level table: str keys; values as described in the module docstring.
    header : str, optional
        Comment text put at the top, one ``# `` line per ``\\n``-separated line of it
        (control characters in it shown escaped, see :func:`escape_control_characters`).

    Returns
    -------
    str
        TOML document ending in a newline.

    Raises
    ------
    TypeError
        For a key that is not a str or a value of a type TOML cannot hold unambiguously.
    """
    lines = [f"# {escape_control_characters(line)}".rstrip() for line in header.split("\n")]
    if not header:
        lines = []
    _table(data, (), lines)
    return "\n".join(lines).lstrip("\n") + "\n"
