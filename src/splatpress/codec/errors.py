"""The codec's error type: every problem with a compressed file ends as a :class:`CorruptFileError`."""

from __future__ import annotations

from splatpress.errors import InputError


class CorruptFileError(InputError):
    """A compressed scene is truncated, corrupted, forged or not ours; the message is one line."""
