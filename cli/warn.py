"""Library warnings as one line on stderr: ``catavs: warning: <message>``, no source path."""

from __future__ import annotations

import sys
import warnings

__all__ = ["one_line_warnings"]


def one_line_warnings() -> None:
    """Route every Python warning (the mcap reader's on a damaged file, numpy's, ...) to one
    line on stderr, without the file and line it was raised at; each distinct message once."""
    from catavs.errors import clean_message

    seen: set[str] = set()

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        text = clean_message(str(message))
        if text not in seen:
            seen.add(text)
            print(f"catavs: warning: {text}", file=sys.stderr)

    warnings.showwarning = show
