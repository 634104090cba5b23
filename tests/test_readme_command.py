"""CI runs the README's quick start as written: the block it reads (``.ci/readme_command.py``) and what it checks."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("readme_command", ROOT / ".ci" / "readme_command.py")
assert _spec is not None and _spec.loader is not None
readme_command = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(readme_command)


def test_the_readme_has_a_quick_start_that_ci_can_run() -> None:
    """The README's quick start is a code block under its heading, uses the console script and names outputs."""
    block = readme_command.quick_start_block((ROOT / "README.md").read_text(encoding="utf-8"))
    text = "\n".join(block)
    assert "pip install" in text and "splatpress" in text
    assert readme_command.outputs(block)


def test_indented_block_after_the_heading() -> None:
    text = ("# Tool\n\n    not this one\n\n## Quick start\n\nSome words.\n\n    first && second \\\n"
            "      --flag\n\n    third\n\nMore words.\n\n    not this either\n")
    assert readme_command.quick_start_block(text) == ["first && second \\", "  --flag", "", "third"]


def test_fenced_block_and_heading_case() -> None:
    text = "### QUICK START (two minutes)\n\n```sh\npip install -e .\nsplatpress example out\n```\n\n    later\n"
    assert readme_command.quick_start_block(text) == ["pip install -e .", "splatpress example out"]


@pytest.mark.parametrize("text", ["# Tool\n\n    cmd\n", "## Quick start\n\nwords only\n\n## Next\n\n    cmd\n",
                                  "## Quick start\n\n```\n```\n"])
def test_missing_heading_or_block_is_an_error(text: str) -> None:
    with pytest.raises(ValueError):
        readme_command.quick_start_block(text)


def test_outputs_are_the_written_paths() -> None:
    block = [".venv/bin/splatpress example ex && .venv/bin/splatpress compress -m ex/model -o 'ex/a b.splatpress' "
             "--report=ex/r.json && splatpress evaluate -m ex/model --compress-report ex/r.json --output ex/t.json"]
    assert readme_command.outputs(block) == ["ex", "ex/a b.splatpress", "ex/r.json", "ex/t.json"]
    assert readme_command.outputs(["splatpress info scene.splatpress"]) == []


def test_main_reports_a_missing_block(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    readme = tmp_path / "README.md"
    readme.write_text("# Tool\n\nno quick start\n", encoding="utf-8")
    assert readme_command.main([str(readme)]) == 1
    assert "no heading starting with 'Quick start'" in capsys.readouterr().err
    readme.write_text("## Quick start\n\n    splatpress info x\n", encoding="utf-8")
    assert readme_command.main(["--outputs", str(readme)]) == 1
    assert readme_command.main([str(readme)]) == 0
    assert capsys.readouterr().out == "splatpress info x\n"
