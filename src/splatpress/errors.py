"""The project's own error types: every failure a user can cause ends as one of these."""

from __future__ import annotations

import os


class SplatpressError(Exception):
    """A user-facing error: the CLI prints ``splatpress: error: <message>`` and exits non-zero.

    Messages are one line and name the file and the problem.
    """


class InputError(SplatpressError):
    """An input file is missing, malformed or unsupported."""


class OutputError(SplatpressError):
    """An output cannot be written: a missing or read-only folder, a folder where a file is due, a full disk.

    ``path`` is the output as the user named it (never a temporary file) and ``reason`` the problem.
    """

    def __init__(self, path: str | os.PathLike[str], reason: str) -> None:
        self.path = os.fspath(path)
        self.reason = " ".join(reason.split())
        super().__init__(f"{self.path}: {self.reason}")
