"""Under CI a skip fails unless allow-listed: pytest run in a subprocess on small test files that skip every way.

Each generated file is run twice with the policy loaded as CI loads it (``tests/conftest.py`` → ``skip_policy``):
once without ``CI`` (the skips stay skips) and once with ``CI=true`` and an allow-list naming one reason (only that
skip passes; every other one, and the collection-time skip, fails).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests import skip_policy

TESTS = Path(__file__).resolve().parent

SKIPPING = '''
import pytest

@pytest.fixture
def needs_thing():
    pytest.skip("the thing is not here")

@pytest.mark.skip(reason="marked skip")
def test_marker():
    pass

@pytest.mark.skipif(True, reason="skipif true")
def test_skipif():
    pass

def test_in_fixture(needs_thing):
    pass

def test_importorskip():
    pytest.importorskip("a_module_that_does_not_exist_anywhere")

def test_imperative():
    pytest.skip("allowed: weights cannot be on disk")

@pytest.mark.xfail(reason="known bug")
def test_xfail():
    assert False

@pytest.mark.xfail(reason="stale marker")
def test_xpass():
    pass

def test_plain():
    pass
'''

CONFTEST = "import skip_policy\n\n\ndef pytest_configure(config):\n    skip_policy.register(config)\n"
OUTCOMES = ("PASSED", "FAILED", "ERROR", "SKIPPED", "XFAIL", "XPASS")


def run(pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch, ci: str | None, allowlist: str,
        **files: str) -> tuple[int, dict[str, set[str]], list[str]]:
    """Run ``files`` in a fresh pytest process (``-v``) with the environment ``CI=ci`` (unset for None) and
    ``allowlist`` as the allow-list: (exit code, {test name: outcomes of its phases}, output lines)."""
    pytester.makepyfile(**files)
    pytester.makeconftest(CONFTEST)
    allow = pytester.path / "allowlist"
    allow.write_text(allowlist, encoding="utf-8")
    monkeypatch.setenv("PYTHONPATH", str(TESTS))
    monkeypatch.setenv("SPLATPRESS_SKIP_ALLOWLIST", str(allow))
    if ci is None:
        monkeypatch.delenv("CI", raising=False)
    else:
        monkeypatch.setenv("CI", ci)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-v")
    outcomes: dict[str, set[str]] = {}
    for line in result.outlines:  # "test_skipping.py::test_marker SKIPPED (marked skip)  [ 12%]"
        parts = line.split()
        if len(parts) >= 2 and "::" in parts[0] and parts[1] in OUTCOMES:
            outcomes.setdefault(parts[0].split("::")[-1], set()).add(parts[1])
    return int(result.ret), outcomes, result.outlines


def test_allowlist_parsing(tmp_path: Path) -> None:
    path = tmp_path / "allow"
    path.write_text("# a comment\n\nexact reason  # why\nweights * on disk\n", encoding="utf-8")
    patterns = skip_policy.load_allowlist(path)
    assert patterns == ["exact reason", "weights * on disk"]
    assert skip_policy.allowed("exact reason", patterns)
    assert skip_policy.allowed("weights cannot be on disk", patterns)
    assert not skip_policy.allowed("exact reason, longer", patterns)
    assert not skip_policy.allowed("the thing is not here", patterns)
    assert skip_policy.load_allowlist(tmp_path / "missing") == []


def test_the_committed_allowlist_is_short() -> None:
    """The allow-list exists and stays short (each entry needs a reason it cannot run in CI)."""
    assert skip_policy.ALLOWLIST.is_file()
    assert len(skip_policy.load_allowlist(skip_policy.ALLOWLIST)) <= 5


def test_outside_ci_skips_stay_skips(pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch) -> None:
    ret, outcomes, lines = run(pytester, monkeypatch, None, "", test_skipping=SKIPPING)
    assert ret == 0, lines
    for name in ("test_marker", "test_skipif", "test_in_fixture", "test_importorskip", "test_imperative"):
        assert outcomes[name] == {"SKIPPED"}, (name, lines)
    assert outcomes["test_xfail"] == {"XFAIL"} and outcomes["test_xpass"] == {"XPASS"}
    assert outcomes["test_plain"] == {"PASSED"}


def test_under_ci_skips_fail_unless_allowlisted(pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch) -> None:
    allow = "# the one allowed reason\nallowed: weights * on disk\n"
    ret, outcomes, lines = run(pytester, monkeypatch, "true", allow, test_skipping=SKIPPING)
    assert ret == 1, lines
    for name in ("test_marker", "test_skipif", "test_in_fixture"):  # skipped in setup: an error at setup
        assert outcomes[name] == {"ERROR"}, (name, lines)
    for name in ("test_importorskip", "test_xfail", "test_xpass"):  # in the call
        assert outcomes[name] == {"FAILED"}, (name, lines)
    assert outcomes["test_imperative"] == {"SKIPPED"}  # allow-listed
    assert outcomes["test_plain"] == {"PASSED"}
    text = "\n".join(lines)
    assert "'the thing is not here' is not on the allow-list" in text
    assert "'known bug' is not on the allow-list" in text
    assert "1 allowed skips" in text and "test_imperative: allowed: weights cannot be on disk" in text


@pytest.mark.parametrize("ci", [None, "true"])
def test_a_module_skipped_at_collection_fails_under_ci(pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch,
                                                      ci: str | None) -> None:
    module = ("import pytest\n\npytest.skip('the whole module', allow_module_level=True)\n\n\n"
              "def test_never():\n    pass\n")
    ret, _, lines = run(pytester, monkeypatch, ci, "", test_module_skip=module, test_other="def test_ok():\n    pass\n")
    text = "\n".join(lines)
    if ci is None:
        assert ret == 0 and "1 passed, 1 skipped" in text, text
    else:
        assert ret != 0 and "'the whole module' is not on the allow-list" in text, text
        assert "1 error" in text
