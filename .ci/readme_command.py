"""The README's quick-start command, read from README.md so that CI runs exactly what a user is told to run.

The marker: the first code block after the first heading whose text starts with "Quick start" (any level, any
case), before the next heading. A code block is either a fenced block (a line starting with three backticks or
tildes, up to the closing fence) or an indented block (consecutive lines indented by four spaces or a tab; blank
lines inside it are kept). Its lines are printed as they are written (indentation removed), to be run by
``bash -e`` in a fresh copy of the repository.

``--outputs`` prints instead what the command says it writes, one path a line: the argument of every ``-o``,
``--output`` and ``--report`` option and the folder of ``splatpress example``. CI checks that each exists after the
command ran. Exits 1 with a one-line message when the heading, the block or any output is missing.

Run: ``python3 .ci/readme_command.py [--outputs] [README.md]``.
"""

from __future__ import annotations

import re
import shlex
import sys
from pathlib import Path

HEADING = re.compile(r"^#{1,6}\s+quick start\b", re.IGNORECASE)
FENCE = re.compile(r"^\s{0,3}(```|~~~)")
OUTPUT_OPTIONS = ("-o", "--output", "--report")


def quick_start_block(text: str) -> list[str]:
    """The lines of the first code block under the "Quick start" heading (see the module docstring)."""
    lines = text.splitlines()
    start = next((i for i, line in enumerate(lines) if HEADING.match(line)), None)
    if start is None:
        raise ValueError("no heading starting with 'Quick start'")
    i = start + 1
    while i < len(lines) and not lines[i].startswith("#"):
        line = lines[i]
        fence = FENCE.match(line)
        if fence:
            body = []
            i += 1
            while i < len(lines) and not lines[i].lstrip().startswith(fence.group(1)):
                body.append(lines[i])
                i += 1
            return _trimmed(body)
        if line.startswith(("    ", "\t")) and line.strip():
            body = []
            while i < len(lines) and (lines[i].startswith(("    ", "\t")) or not lines[i].strip()):
                body.append(lines[i][4:] if lines[i].startswith("    ") else lines[i][1:])
                i += 1
            return _trimmed(body)
        i += 1
    raise ValueError("no code block under the 'Quick start' heading")


def _trimmed(body: list[str]) -> list[str]:
    while body and not body[-1].strip():
        body.pop()
    if not body:
        raise ValueError("the 'Quick start' code block is empty")
    return body


def outputs(block: list[str]) -> list[str]:
    """What the command writes: ``-o`` / ``--output`` / ``--report`` arguments and ``splatpress example``'s folder."""
    lexer = shlex.shlex("\n".join(block), posix=True, punctuation_chars=True)
    lexer.whitespace_split = True
    tokens = list(lexer)
    found = []
    for i, tok in enumerate(tokens):
        if tok in OUTPUT_OPTIONS and i + 1 < len(tokens):
            found.append(tokens[i + 1])
        elif any(tok.startswith(opt + "=") for opt in OUTPUT_OPTIONS if opt.startswith("--")):
            found.append(tok.split("=", 1)[1])
        elif Path(tok).name == "splatpress" and i + 2 < len(tokens) and tokens[i + 1] == "example":
            found.append(tokens[i + 2])
    return list(dict.fromkeys(found))


def main(argv: list[str]) -> int:
    want_outputs = "--outputs" in argv
    paths = [a for a in argv if a != "--outputs"]
    readme = Path(paths[0] if paths else "README.md")
    try:
        block = quick_start_block(readme.read_text(encoding="utf-8"))
        result = outputs(block) if want_outputs else block
        if want_outputs and not result:
            raise ValueError("the quick-start command names no output (-o, --output, --report, splatpress example)")
    except (OSError, ValueError) as exc:
        print(f"{readme}: {exc}", file=sys.stderr)
        return 1
    print("\n".join(result))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
