"""Every error class of bt_search, at the bottom of the package so every room can raise it.

- :class:`TreeError` (with :class:`Location` and :func:`did_you_mean`): a mistake in a
  tree file or its overrides, reported as ``FILE:LINE:COL: error: message``;
- :class:`UsageError`: an impossible request on the command line;
- :class:`SearchError` and :class:`PlannerUnavailableError`: a tree asked for something
  the backend or this build cannot do;
- :class:`DatasetError`: a heap dataset file that cannot be read.

The command line prints ``str(error)`` and exits non-zero, so a user never sees a Python
traceback for a mistake of theirs.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

COMMAND_LINE = "<command line>"


@dataclass(frozen=True)
class Location:
    """A place in a tree file: 1-based ``line`` and ``col``; ``file`` None is the command line."""

    file: str | None = None
    line: int | None = None
    col: int | None = None

    def __str__(self) -> str:
        """``FILE:LINE:COL``, ``FILE`` alone without a line, ``<command line>`` without a file."""
        if self.file is None:
            return COMMAND_LINE
        if self.line is None:
            return self.file
        if self.col is None:
            return f"{self.file}:{self.line}"
        return f"{self.file}:{self.line}:{self.col}"


class TreeError(Exception):
    """A mistake in a tree file or its command-line overrides, with its location.

    ``str(error)`` is exactly ``FILE:LINE:COL: error: message`` (1-based line and column),
    ``FILE: error: message`` when only the file is known, and
    ``<command line>: error: message`` when there is no file (a ``--set`` override).
    """

    def __init__(
        self,
        message: str,
        file: str | None = None,
        line: int | None = None,
        col: int | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.file = file
        self.line = line
        self.col = col

    @classmethod
    def at(cls, where: Location | None, message: str) -> TreeError:
        """A TreeError at ``where`` (None: the command line)."""
        if where is None:
            return cls(message)
        return cls(message, file=where.file, line=where.line, col=where.col)

    @property
    def location(self) -> Location:
        """Where the error is, as a :class:`Location`."""
        return Location(self.file, self.line, self.col)

    def __str__(self) -> str:
        return f"{self.location}: error: {self.message}"

    def __reduce__(self) -> tuple[object, ...]:
        # Keep the location when pickled (benchmark workers pass errors between processes).
        return (type(self), (self.message, self.file, self.line, self.col))


def did_you_mean(word: object, choices: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``choices`` to ``word``, or ``""``."""
    if not isinstance(word, str):
        return ""
    options = [c for c in choices if isinstance(c, str)]
    close = difflib.get_close_matches(word, options, n=1, cutoff=0.6)
    if not close:
        # Case slips ("Sequence") are worth a suggestion even when difflib's ratio is low.
        close = [c for c in options if c.lower() == word.lower()][:1]
    return f" (did you mean '{close[0]}'?)" if close else ""


class UsageError(Exception):
    """An impossible request on the command line (a heap size the bin cannot hold, an
    unknown backend, a corrupt dataset): ``bt-search: error: ...`` with status 2."""


class SearchError(RuntimeError):
    """A tree asked for something this backend or build cannot do (reported, not a crash)."""


class PlannerUnavailableError(SearchError):
    """A planner was asked for that this observation or build cannot provide."""


class DatasetError(Exception):
    """A dataset file that cannot be read: ``str()`` is ``"FILE: what is wrong"``."""

    def __init__(self, path: str | Path, message: str, line: int | None = None) -> None:
        self.path = str(path)
        self.line = line
        self.message = message
        where = f"{self.path}: line {line}: " if line is not None else f"{self.path}: "
        super().__init__(where + message)
