"""The published figures cannot drift from the runs that measured them.

Each results table in the README and ``docs/`` sits right below a marker naming its results file, ``<!-- results:
benchmarks/results/NAME.json -->``. The file records the command that wrote it; the test imports that benchmark
script, regenerates the table from the file's ``results`` with the script's own ``markdown(results)`` function
(which a benchmark whose table a page quotes defines and passes to ``write_results``), and requires the page's
table, the regenerated one and the ``NAME.md`` the script wrote to be the same text. It also requires every results
file to say which command, commit and date produced it, and no committed page or results file to carry an absolute
path of the machine that wrote it.
"""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
MARKER = re.compile(r"^<!-- results: (?P<file>benchmarks/results/[\w./-]+\.json) -->\s*$")
ABSOLUTE = re.compile(rb"(?<![\w.~-])/(?:root|work|home)/")


def pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("**/*.md"))]


def tables_after(lines: list[str], start: int) -> list[str]:
    """The markdown table that begins on line ``start`` (its lines, stripped of trailing spaces)."""
    table = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        table.append(line.rstrip())
    return table


def first_table(text: str) -> list[str]:
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("|"):
            return tables_after(lines, i)
    return []


def marked_tables(page: Path) -> list[tuple[int, str, list[str]]]:
    """(line number, results file, table lines) for every marker of ``page``."""
    lines = page.read_text(encoding="utf-8").splitlines()
    found = []
    for i, line in enumerate(lines):
        m = MARKER.match(line)
        if m:
            found.append((i + 1, m["file"], tables_after(lines, i + 1)))
    return found


def script_markdown(results_file: Path) -> str:
    """The table text that the script which wrote ``results_file`` makes from the file's ``results``."""
    data = json.loads(results_file.read_text(encoding="utf-8"))
    words = data["command"].split()
    assert words[:2] == ["python", "-m"] and words[2].startswith("benchmarks."), data["command"]
    module = importlib.import_module(words[2])
    return module.markdown(data["results"])


MARKED = [(page, line, file, table) for page in pages() for line, file, table in marked_tables(page)]


def test_the_readme_has_a_results_table():
    assert any(page.name == "README.md" and page.parent == ROOT for page, *_ in MARKED)


@pytest.mark.parametrize(("page", "line", "file", "table"), MARKED,
                         ids=[f"{p.relative_to(ROOT)}:{n}" for p, n, _, _ in MARKED])
def test_table_equals_its_results_file(page, line, file, table):
    where = f"{page.relative_to(ROOT)}:{line}"
    results_file = ROOT / file
    assert results_file.is_file(), f"{where} names {file}, which does not exist"
    assert table, f"{where}: no table right below the marker"
    regenerated = first_table(script_markdown(results_file))
    assert table == regenerated, f"{where}: the table is not the one {file} gives; copy it from {file[:-5]}.md"
    written = first_table(results_file.with_suffix(".md").read_text(encoding="utf-8"))
    assert written == regenerated, f"{file[:-5]}.md is not what its script makes of {file}: rerun the script"


def results_files() -> list[Path]:
    return sorted(p for p in RESULTS.rglob("*") if p.is_file())


@pytest.mark.parametrize("path", [p for p in results_files() if p.suffix == ".json"],
                         ids=lambda p: str(p.relative_to(RESULTS)))
def test_results_file_says_how_it_was_made(path):
    data = json.loads(path.read_text(encoding="utf-8"))
    for key in ("command", "commit", "date", "results"):
        assert key in data, f"{path.relative_to(ROOT)} has no {key!r}: write it with results_io.write_results"
    assert data["command"].startswith("python -m benchmarks."), data["command"]
    assert re.fullmatch(r"[0-9a-f]{40}", data["commit"]), data["commit"]


@pytest.mark.parametrize("path", [p for p in results_files() if p.suffix == ".md"],
                         ids=lambda p: str(p.relative_to(RESULTS)))
def test_results_table_names_its_run(path):
    first = path.read_text(encoding="utf-8").splitlines()[0]
    assert re.fullmatch(r"<!-- written by `python -m benchmarks\.\S+.*` at commit [0-9a-f]{12} on \S+ -->", first), \
        f"{path.relative_to(ROOT)} does not start with the line results_io.write_results gives it"


def test_every_results_file_is_json_or_its_table():
    """Only what :func:`results_io.write_results` writes lives in ``benchmarks/results`` (no hand-merged files),
    and plots beside the results file of the run that drew them."""
    for path in results_files():
        where = path.relative_to(ROOT)
        if path.suffix in (".png", ".svg"):
            assert any(path.parent.glob("*.json")), f"{where}: a plot with no results file beside it"
            continue
        assert path.suffix in (".json", ".md"), f"{where} is not a results file"
        if path.suffix == ".md":
            assert path.with_suffix(".json").is_file(), f"{where} has no results JSON"


def published_files() -> list[Path]:
    return [*pages(), *results_files()]


def test_no_absolute_paths_in_published_files():
    bad = []
    for path in published_files():
        for n, line in enumerate(path.read_bytes().splitlines(), 1):
            if ABSOLUTE.search(line):
                bad.append(f"{path.relative_to(ROOT)}:{n}: {line.decode('utf-8', 'replace').strip()[:120]}")
    assert not bad, "absolute paths of the measuring machine (write them relative or as ~/...):\n" + "\n".join(bad)


def test_absolute_path_rule_catches_the_forms_it_names():
    """The rule of the test above, on the forms it must refuse and those it must let through."""
    for text in (b"/root/.cache/x", b"see /work/shared/data", b"(/home/user/a)", b'"/root/"'):
        assert ABSOLUTE.search(text), text
    for text in (b"~/.cache/splatpress", b"benchmarks/results/x.json", b"../shared/data", b"a/work/b"):
        assert not ABSOLUTE.search(text), text


def test_sources_cite_no_design_notes_outside_the_project():
    """Docstrings cite the thesis's equations or a page of ``docs/``, not design notes the project does not hold."""
    cited = [f"{p.relative_to(ROOT)}:{n}" for p in sorted((ROOT / "src").rglob("*.py"))
             for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1) if "DESIGN §" in line]
    assert not cited, "cites DESIGN §: " + ", ".join(cited)


def test_docs_cited_by_the_sources_exist():
    missing = sorted({f"{p.relative_to(ROOT)}: {m}" for p in sorted((ROOT / "src").rglob("*.py"))
                      for m in re.findall(r"docs/[\w-]+\.md", p.read_text(encoding="utf-8"))
                      if not (ROOT / m).is_file()})
    assert not missing, "cite pages that do not exist: " + ", ".join(missing)


def test_results_commands_carry_no_absolute_path():
    """What a benchmark records as its command: absolute paths, whole or after ``NAME=``, become relative (to the
    repository, else ``~/``, else the bare name); other arguments are kept as given."""
    from benchmarks.results_io import ROOT as BENCH_ROOT
    from benchmarks.results_io import portable

    assert portable("fox=/nowhere/of/ours/report.json") == "fox=report.json"
    assert portable(str(BENCH_ROOT / "docs" / "results.md")) == "docs/results.md"
    assert portable(str(Path.home() / ".cache" / "x.ply")) == "~/.cache/x.ply"
    assert [portable(a) for a in ("--only", "fox", "a=b", "rel/path.json")] == ["--only", "fox", "a=b", "rel/path.json"]
