"""The package layout: data flows one way, so a module imports only from layers at or below its own.

Read from the sources with :mod:`ast` (every ``import`` and ``from … import``, including those inside functions),
so the layering cannot drift without this test failing. The layers, bottom to top, are the ones the package
docstrings describe.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "splatpress"

#: Module (or package) prefix → layer. The longest matching prefix wins.
LAYERS: dict[str, int] = {
    "splatpress.errors": 0,
    "splatpress.defaults": 0,
    "splatpress.scene": 0,
    "splatpress.cameras": 0,
    "splatpress.sh": 0,
    "splatpress.background": 0,
    "splatpress.io": 1,
    "splatpress.kernels": 2,
    "splatpress.render": 3,
    "splatpress.evaluate": 4,
    "splatpress.stages": 5,
    "splatpress.codec": 6,
    "splatpress.encoder": 7,
    "splatpress.cluster": 7,
    "splatpress.train": 7,
    "splatpress.rate_control": 8,
    "splatpress.app": 9,
    "splatpress.cli": 10,
    "splatpress.__main__": 10,
}

#: Imports that the layer order allows but the design does not: each layer knows only its own job.
FORBIDDEN: dict[str, tuple[str, ...]] = {
    # the codec knows scenes and bytes, not the INRIA model-folder layout
    "splatpress.codec": ("splatpress.io.model_folder", "splatpress.io.dataset"),
}

#: The longest a module may be, and the modules allowed above it until they are split (none now).
MAX_LINES = 600
#: A module over this many lines says why at the top of its docstring ("Long (over 400 lines) because …").
LONG_LINES = 400
MAX_LONG_MODULES = 3
OVER_LIMIT: set[str] = set()


def module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer_of(module: str) -> int | None:
    best = None
    for prefix, layer in LAYERS.items():
        if (module == prefix or module.startswith(prefix + ".")) and (best is None or len(prefix) > len(best[0])):
            best = (prefix, layer)
    return None if best is None else best[1]


def imported_modules(path: Path, source: str | None = None) -> list[tuple[int, str]]:
    """(line, module) for every splatpress module ``path`` (or ``source``, as if at ``path``) imports;
    ``from splatpress import x`` names ``splatpress.x`` when that is a module, else ``splatpress``."""
    text = path.read_text(encoding="utf-8") if source is None else source
    tree = ast.parse(text, filename=str(path))
    package = module_name(path).rsplit(".", 1)[0] if path.name != "__init__.py" else module_name(path)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names if alias.name.split(".")[0] == "splatpress"]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            if base.split(".")[0] != "splatpress":
                continue
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                is_module = (SRC.parent / sub.replace(".", "/")).with_suffix(".py").is_file() or (
                    SRC.parent / sub.replace(".", "/") / "__init__.py").is_file()
                found.append((node.lineno, sub if is_module else base))
    return found


SOURCES = sorted(SRC.rglob("*.py"))


def test_every_module_has_a_layer() -> None:
    missing = [module_name(p) for p in SOURCES if p != SRC / "__init__.py" and layer_of(module_name(p)) is None]
    assert not missing, f"modules outside every layer (add them to LAYERS): {missing}"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: module_name(p))
def test_imports_go_down_the_layers(path: Path) -> None:
    me = module_name(path)
    if me == "splatpress":  # the package face re-exports the types and the ply reader
        return
    mine = layer_of(me)
    assert mine is not None
    wrong = []
    for line, other in imported_modules(path):
        theirs = layer_of(other)
        if other == "splatpress":
            theirs = 0  # ``from splatpress import __version__``
        if theirs is None or theirs > mine:
            wrong.append(f"line {line}: {other} (layer {theirs}) from layer {mine}")
        for prefix, banned in FORBIDDEN.items():
            if me == prefix or me.startswith(prefix + "."):
                wrong += [f"line {line}: {other} is not {prefix}'s business" for b in banned
                          if other == b or other.startswith(b + ".")]
    assert not wrong, f"{me} imports upward or across:\n" + "\n".join(wrong)


def test_layer_check_sees_an_upward_import() -> None:
    """The checker itself: lazy, relative and ``from package import module`` imports are all found."""
    code = ("def f():\n    from splatpress.app.references import choose_views\n"
            "from . import ply\nfrom splatpress import render\n")
    found = imported_modules(SRC / "io" / "probe.py", code)
    assert sorted(found) == [(2, "splatpress.app.references"), (3, "splatpress.io.ply"), (4, "splatpress.render")]
    assert layer_of("splatpress.app.references") > layer_of("splatpress.io.ply")


def test_module_sizes() -> None:
    sizes = {module_name(p): len(p.read_text(encoding="utf-8").splitlines()) for p in SOURCES}
    too_long = {m: n for m, n in sizes.items() if n > MAX_LINES and m not in OVER_LIMIT}
    assert not too_long, f"modules over {MAX_LINES} lines: {too_long}"
    long = {m for m, n in sizes.items() if n > LONG_LINES and m not in OVER_LIMIT}
    assert len(long) <= MAX_LONG_MODULES, f"more than {MAX_LONG_MODULES} modules over {LONG_LINES} lines: {long}"
    unexplained = [m for m in long if "Long (over 400 lines) because" not in
                   (SRC.parent / m.replace(".", "/")).with_suffix(".py").read_text(encoding="utf-8")[:1500]]
    assert not unexplained, f"long modules that do not say why at their top: {unexplained}"
