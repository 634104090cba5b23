"""The project's own error type: every failure a user can cause ends as one of these."""

from __future__ import annotations


class SplatpressError(Exception):
    """A user-facing error: the CLI prints ``splatpress: error: <message>`` and exits non-zero.

    Messages are one line and name the file and the problem.
    """


class InputError(SplatpressError):
    """An input file is missing, malformed or unsupported."""
