"""A pytest plugin for tools/mutate.py: tells a test that caught a mutant from one that broke.

A mutant counts as killed only when a test's own body fails on a value: an ``AssertionError``
(``assert``, ``pytest.raises(..., match=...)``, ``numpy.testing``), pytest's ``Failed``
(``DID NOT RAISE``, ``pytest.fail``), a strict xfail that passed, or a zjhvo error
(``zjhvo.errors.ZjhvoError``: zjhvo refusing what the test hands it). An error in a fixture's set-up
or tear-down, or any other exception in the body (``TypeError``, ``KeyError``, a Ray actor's
crash), is recorded but kills nothing: it says the test could not run, not that it saw a wrong
value.

Loaded with ``-p tools.mutant_verdict``; each failed phase is written as one JSON line to the file
named by ``ZJHVO_MUTANT_VERDICTS``, and the run stops at the first kill (the whole suite is not
needed once one test has caught the mutant; errors do not stop it, so a later test may still).
Works with and without pytest-xdist: workers label their reports, the controller writes and stops.
"""

from __future__ import annotations

import json
import os
from collections.abc import Generator
from typing import Any

import pytest

KEY = "mutant_verdict"


def verdict_of(excinfo: pytest.ExceptionInfo[BaseException] | None) -> str:
    """``kill`` for a failure on a value, ``error`` for anything else."""
    if excinfo is None:
        return "kill"  # a strict xfail that passed: the test's expectation changed
    from _pytest.outcomes import Failed

    if excinfo.errisinstance((AssertionError, Failed)):
        return "kill"
    try:
        from zjhvo.errors import ZjhvoError
    except ImportError:  # the mutant broke the package's import: no test body ran
        return "error"
    return "kill" if excinfo.errisinstance(ZjhvoError) else "error"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(
    item: pytest.Item, call: pytest.CallInfo[None]
) -> Generator[None, Any, None]:
    outcome = yield
    report = outcome.get_result()
    if not report.failed:
        return
    kind = verdict_of(call.excinfo) if report.when == "call" else "error"
    report.user_properties.append((KEY, kind))


class _Controller:
    def __init__(self, config: pytest.Config, path: str) -> None:
        self.config = config
        self.path = path
        self.session: pytest.Session | None = None

    def pytest_sessionstart(self, session: pytest.Session) -> None:
        self.session = session

    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        kinds = [v for k, v in report.user_properties if k == KEY]
        if not report.failed or not kinds:
            return
        crash = getattr(report.longrepr, "reprcrash", None)
        message = crash.message if crash is not None else str(report.longrepr)
        line = {
            "test": report.nodeid,
            "phase": report.when,
            "verdict": kinds[-1],
            "message": message.splitlines()[0][:300] if message else "",
        }
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(line) + "\n")
        if kinds[-1] == "kill":
            why = f"mutant killed by {report.nodeid}"
            dsession = self.config.pluginmanager.getplugin("dsession")
            if dsession is not None:
                dsession.shouldstop = why
            if self.session is not None:
                self.session.shouldstop = why


def pytest_configure(config: pytest.Config) -> None:
    path = os.environ.get("ZJHVO_MUTANT_VERDICTS")
    if path and not hasattr(config, "workerinput"):
        config.pluginmanager.register(_Controller(config, path), "mutant-verdict-controller")
