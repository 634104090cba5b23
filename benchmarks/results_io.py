"""Results files: every figure the README or ``docs/`` quotes is read from one of these.

A benchmark calls :func:`write_results` once with what it measured. The JSON file records the command that wrote
it, the commit it ran at (and whether the tree had uncommitted changes) and the date, so that any figure can be
traced to its run and rerun. Paths inside a results file are written relative to the repository root (or to the
home directory as ``~/...``), never as this machine's absolute paths.

``--smoke`` runs (tiny inputs, for CI) must not overwrite the committed results: with ``smoke=True`` the files go
to ``$SPLATPRESS_RESULTS_DIR`` if set, else to a ``splatpress-smoke`` folder in the system's temporary directory.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def relative(path: str | os.PathLike[str]) -> str:
    """``path`` relative to the repository root, else ``~/...`` under the home directory, else its name."""
    p = Path(path).expanduser().resolve()
    for base, prefix in ((ROOT, ""), (Path.home(), "~/")):
        try:
            return prefix + p.relative_to(base).as_posix()
        except ValueError:
            continue
    return p.name


def _git(*args: str) -> str:
    try:
        out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip()


def portable(arg: str) -> str:
    """A command-line argument with its absolute path (the whole argument, or the value of ``NAME=PATH``) made
    :func:`relative`, so that a results file names no folder of the machine that ran it."""
    name, sep, value = arg.rpartition("=")
    return f"{name}{sep}{relative(value)}" if os.path.isabs(value) else arg


def provenance() -> dict[str, Any]:
    """The command line (script path relative to the root, every absolute path :func:`portable`), commit, dirty
    flag, UTC date and machine of this run."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    args = [portable(a) for a in sys.argv[1:]]
    if spec is not None and spec.name:  # run as ``python -m benchmarks.NAME``
        argv = ["-m", spec.name, *args]
    else:
        argv = [relative(sys.argv[0]) if sys.argv and sys.argv[0] else "python", *args]
    return {
        "command": "python " + " ".join(argv),
        "commit": _git("rev-parse", "HEAD") or "unknown",
        # changes to the code, not to the results a run writes as it goes (a benchmark over several fixtures
        # saves its files after each one)
        "dirty": bool(_git("status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)benchmarks/results")),
        "date": datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat(),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
    }


def results_dir(smoke: bool = False) -> Path:
    """Where results go: ``benchmarks/results``, or for smoke runs ``$SPLATPRESS_RESULTS_DIR`` / a temp folder."""
    if not smoke:
        return RESULTS
    env = os.environ.get("SPLATPRESS_RESULTS_DIR")
    return Path(env) if env else Path(tempfile.gettempdir()) / "splatpress-smoke"


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_results(name: str, results: dict[str, Any], markdown: str | None = None, smoke: bool = False) -> Path:
    """Write ``<results dir>/<name>.json`` (provenance + ``results``) and, if given, ``<name>.md``.

    ``name`` may contain a folder (``"compare_formats/results"``). The markdown gets a first line naming the
    command, commit and date, so a table copied from it can be traced too. Returns the JSON path.
    """
    meta = provenance()
    base = results_dir(smoke) / name
    json_path = base.with_suffix(".json")
    _atomic_write(json_path, json.dumps({**meta, "results": results}, indent=2, ensure_ascii=False) + "\n")
    if markdown is not None:
        head = f"<!-- written by `{meta['command']}` at commit {meta['commit'][:12]} on {meta['date']} -->\n\n"
        _atomic_write(base.with_suffix(".md"), head + markdown.rstrip() + "\n")
    return json_path


def read_results(name: str) -> dict[str, Any]:
    """The committed results file ``benchmarks/results/<name>.json`` (provenance and ``results``)."""
    return json.loads((RESULTS / name).with_suffix(".json").read_text(encoding="utf-8"))
