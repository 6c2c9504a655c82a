"""One progress line that updates in place on a terminal and scrolls elsewhere.

On a TTY each :meth:`ProgressLine.update` rewrites the line (``\\r``, padded
over the previous text); when the stream is a pipe or a file (a CI log, ``| tee``)
every update is its own newline-terminated line, so nothing is lost or glued.
"""
from __future__ import annotations

import sys
from typing import TextIO

__all__ = ["ProgressLine", "is_tty"]


def is_tty(stream: TextIO) -> bool:
    """``stream`` is an interactive terminal (False for pipes, files, StringIO)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


class ProgressLine:
    """``update(text)`` per tick, ``end()`` before printing anything else."""

    def __init__(self, stream: TextIO | None = None, tty: bool | None = None):
        self.stream = sys.stdout if stream is None else stream
        self.tty = is_tty(self.stream) if tty is None else tty
        self._width = 0  # characters of the line now on screen (TTY only)

    def update(self, text: str) -> None:
        if self.tty:
            pad = " " * max(0, self._width - len(text))
            self.stream.write("\r" + text + pad)
            self._width = len(text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def end(self) -> None:
        """Finish an in-place line so that the next output starts on its own line."""
        if self.tty and self._width:
            self.stream.write("\n")
            self.stream.flush()
        self._width = 0
