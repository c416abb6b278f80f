"""Text for a terminal or a log: control characters in names (file names, a camera's Make/Model) escaped.

File names and metadata strings come from whoever made the files. An escape sequence in them would
drive the terminal (colours, an OSC window title, cursor moves), a carriage return would overwrite
what was printed, and a newline would forge an extra ``ptc:`` line in a log. Every human-facing
output passes them through :func:`printable`; the JSON outputs keep the exact strings.
"""

from __future__ import annotations

import unicodedata

#: Unicode categories escaped: controls (C0, C1, DEL), format characters (bidirectional overrides
#: such as U+202E, which reorder what follows), line and paragraph separators.
ESCAPED_CATEGORIES = frozenset({"Cc", "Cf", "Zl", "Zp"})


def _escape(char: str) -> str:
    code = ord(char)
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}"


def printable(text: object, keep_newlines: bool = False) -> str:
    """``text`` with every control, format or separator character written as ``\\xNN``/``\\uNNNN``.

    ``keep_newlines`` keeps ``\\n`` and ``\\t`` (for a multi-line table whose values were escaped
    one by one); otherwise the result is a single line.
    """
    kept = "\n\t" if keep_newlines else ""
    text = str(text)
    if text.isprintable() and not kept:  # the common case, fast
        return text
    return "".join(c if c in kept or unicodedata.category(c) not in ESCAPED_CATEGORIES else _escape(c)
                   for c in text)


def whole(value: float) -> str:
    """``value`` rounded to a whole number, without the ``-0`` of a small negative (a bin just below black)."""
    text = f"{value:.0f}"
    return "0" if text == "-0" else text
