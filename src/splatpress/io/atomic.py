"""Atomic file output: write to a temporary file (or folder) beside the target, then rename.

A failed or interrupted command never leaves a partial output file behind, and an output that cannot be written
ends as one :class:`~splatpress.errors.OutputError` naming the output, not the temporary file.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO, Literal

from splatpress.errors import OutputError

OutputKind = Literal["file", "folder", "model"]


def _reason(error: OSError) -> str:
    return f"cannot write ({error.strerror or error})"


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def check_output(path: str | os.PathLike[str], kind: OutputKind) -> None:
    """Refuse, before any work is done, an output that cannot be written.

    ``kind`` is ``"file"``, ``"folder"``, or ``"model"`` (a ``.ply`` file, else an INRIA model folder). The
    output's parent folder must exist (a mistyped path is not turned into a tree of new folders), a file may not
    be an existing folder nor a folder an existing file, and the folder that will hold the output must accept a
    new file: one is created there and removed, which is the only test that holds for read-only mounts, ACLs and
    root alike.
    """
    target = Path(path)
    folder = kind == "folder" or (kind == "model" and target.suffix.lower() != ".ply")
    if target.is_dir() and not folder:
        raise OutputError(target, "is a folder; expected a file name")
    if target.exists() and not target.is_dir() and folder:
        raise OutputError(target, "exists and is not a folder")
    where = target if target.is_dir() else target.parent
    if not where.is_dir():
        reason = "is not a folder" if where.exists() else "does not exist"
        raise OutputError(target, f"cannot write: the folder {where} {reason}")
    try:
        fd, probe = tempfile.mkstemp(prefix=".splatpress-probe.", dir=where)
    except OSError as error:
        raise OutputError(target, f"cannot write in {where} ({error.strerror or error})") from None
    os.close(fd)
    os.unlink(probe)


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str]) -> Iterator[BinaryIO]:
    """Open a binary temporary file next to ``path``; on success rename it onto ``path``.

    The file gets the permissions a plain ``open`` would give (0666 less the umask), not the temporary file's
    0600. An ``OSError`` without a file name raised while writing (a full disk, a quota, an I/O error) is the
    write's, and becomes an :class:`OutputError` naming ``path``; on any failure the temporary file is removed.
    """
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as error:
        raise OutputError(target, _reason(error)) from None
    try:
        with os.fdopen(fd, "wb") as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
    except OSError as error:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if error.filename is not None and error.filename != tmp:
            raise
        raise OutputError(target, _reason(error)) from None
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_write(path) as handle:
        handle.write(data)


@contextlib.contextmanager
def atomic_folder(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary folder beside ``path`` to write a multi-file output into; on success its files move to ``path``.

    If ``path`` does not exist the folder is renamed onto it in one step; otherwise each file is renamed into place
    (replacing a file of the same name) and the rest of ``path`` is left alone. On failure the temporary folder and
    everything in it are removed, so ``path`` is as it was. Errors name the file under ``path``, not the staged
    one.
    """
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    except OSError as error:
        raise OutputError(target, _reason(error)) from None
    try:
        yield stage
        if not target.exists():
            os.chmod(stage, 0o777 & ~_umask())
            os.rename(stage, target)
            return
        for file in sorted(p for p in stage.rglob("*") if not p.is_dir()):
            final = target / file.relative_to(stage)
            final.parent.mkdir(parents=True, exist_ok=True)
            os.replace(file, final)
        shutil.rmtree(stage)
    except OutputError as error:
        shutil.rmtree(stage, ignore_errors=True)
        staged = Path(error.path)
        named = target / staged.relative_to(stage) if staged.is_relative_to(stage) else staged
        raise OutputError(named, error.reason) from None
    except OSError as error:
        shutil.rmtree(stage, ignore_errors=True)
        if error.filename is not None and not str(error.filename).startswith(str(stage)):
            raise
        raise OutputError(target, _reason(error)) from None
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
