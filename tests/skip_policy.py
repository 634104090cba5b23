"""Under CI, a skipped test is a failure unless its reason is on the allow-list ``.ci/skip-allowlist``.

A skip that nobody reads hides a failure: a renamed function, a missing dataset or a reference library that no
longer imports would otherwise turn a red test into a quiet "s". With the environment variable ``CI`` set to a true
value (``true``, ``1``, ``yes``; what CI services set) every skip report becomes a failure naming its reason, except
when the reason matches a line of the allow-list. Covered, since all of them end in a skip report:

- ``pytest.skip()`` in a test or a fixture, ``skip`` / ``skipif`` markers, ``pytest.importorskip`` (the test's
  setup or call report);
- a module skipped at collection (``pytest.skip(..., allow_module_level=True)``, a module-level ``importorskip``):
  the collection report, so the run stops with a collection error;
- ``xfail`` (marker or ``pytest.xfail()``): an expected failure is a failure nobody looks at, and a non-strict
  ``xfail`` that passes is a stale marker; both fail unless the xfail reason is allow-listed.

The allow-list has one reason a line, ``#`` starting a comment; a line matches a reason exactly or as an
``fnmatch`` pattern (``*``, ``?``). ``SPLATPRESS_SKIP_ALLOWLIST`` names another file (for this module's own test).
Outside CI nothing changes.
"""

from __future__ import annotations

import fnmatch
import os
from pathlib import Path

import pytest

ALLOWLIST = Path(__file__).resolve().parents[1] / ".ci" / "skip-allowlist"


def under_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in {"1", "true", "yes"}


def allowlist_path() -> Path:
    env = os.environ.get("SPLATPRESS_SKIP_ALLOWLIST")
    return Path(env) if env else ALLOWLIST


def load_allowlist(path: Path) -> list[str]:
    """The reasons (patterns) of ``path``: one a line, blank lines and ``#`` comments left out."""
    if not path.is_file():
        return []
    lines = (line.split("#", 1)[0].strip() for line in path.read_text(encoding="utf-8").splitlines())
    return [line for line in lines if line]


def allowed(reason: str, patterns: list[str]) -> bool:
    return any(reason == p or fnmatch.fnmatchcase(reason, p) for p in patterns)


def skip_reason(report: pytest.TestReport | pytest.CollectReport) -> str:
    """The reason a skip report carries, without pytest's ``Skipped: `` prefix."""
    longrepr = report.longrepr
    reason = longrepr[2] if isinstance(longrepr, tuple) and len(longrepr) == 3 else str(longrepr)
    return reason.removeprefix("Skipped: ").strip()


def _fail(report: pytest.TestReport | pytest.CollectReport, what: str, reason: str) -> None:
    report.outcome = "failed"
    report.longrepr = (f"{what} under CI (CI={os.environ.get('CI')}): {reason!r} is not on the allow-list "
                       f"{allowlist_path().name} (.ci/); fix the cause, or allow-list the reason with why")
    if hasattr(report, "wasxfail"):
        del report.wasxfail


class SkipPolicy:
    """The plugin object: registered by ``tests/conftest.py`` when ``CI`` is set."""

    def __init__(self, patterns: list[str]) -> None:
        self.patterns = patterns
        self.allowed: list[str] = []

    def _check(self, report: pytest.TestReport | pytest.CollectReport) -> None:
        wasxfail = getattr(report, "wasxfail", None)
        if wasxfail is not None:  # xfailed (outcome skipped) or a non-strict xpass (outcome passed)
            reason = wasxfail.removeprefix("reason: ").strip()
            what = "xfail" if report.skipped else "xpass of a non-strict xfail"
        elif report.skipped:
            reason, what = skip_reason(report), "skip"
        else:
            return
        if allowed(reason, self.patterns):
            self.allowed.append(f"{report.nodeid}: {reason}")
        else:
            _fail(report, what, reason)

    @pytest.hookimpl(hookwrapper=True, tryfirst=True)
    def pytest_runtest_makereport(self, item: pytest.Item, call: pytest.CallInfo[None]):
        outcome = yield
        self._check(outcome.get_result())

    @pytest.hookimpl(hookwrapper=True, tryfirst=True)
    def pytest_make_collect_report(self, collector: pytest.Collector):
        outcome = yield
        self._check(outcome.get_result())

    def pytest_terminal_summary(self, terminalreporter) -> None:
        terminalreporter.write_line(f"CI: skips fail unless allow-listed in {allowlist_path().name} "
                                    f"({len(self.patterns)} reasons); {len(self.allowed)} allowed skips")
        for line in self.allowed:
            terminalreporter.write_line(f"  allowed: {line}")


def register(config: pytest.Config) -> None:
    """Register :class:`SkipPolicy` on ``config`` when running under CI."""
    if under_ci() and not config.pluginmanager.has_plugin("splatpress-skip-policy"):
        config.pluginmanager.register(SkipPolicy(load_allowlist(allowlist_path())), "splatpress-skip-policy")


def pytest_configure(config: pytest.Config) -> None:
    """For ``-p skip_policy``: the same as the conftest's registration."""
    register(config)
