"""tools/mutate.py counts a mutant as killed only when a test fails on a value: an error in a
fixture, or a crash in a test's body, is a test that could not look, not one that caught it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CASES = """
import pytest
from zjhvo.errors import LayoutError

@pytest.fixture
def broken():
    raise RuntimeError("the fixture broke")

def test_fixture_error(broken):
    pass

def test_crash():
    raise TypeError("a crash, not a value")

def test_passes():
    pass

def test_refused():
    raise LayoutError("zjhvo refused the input")

def test_wrong_value():
    assert 1 + 1 == 3

def test_did_not_raise():
    with pytest.raises(LayoutError):
        pass
"""


def verdicts(tmp_path: Path, *args: str) -> list[dict[str, str]]:
    (tmp_path / "test_cases.py").write_text(CASES)
    log = tmp_path / "verdicts.jsonl"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "ZJHVO_MUTANT_VERDICTS": str(log)}
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p"]
    cmd += ["tools.mutant_verdict", "-o", "addopts=", "test_cases.py", *args]
    subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    return [json.loads(line) for line in log.read_text().splitlines()]


def test_errors_kill_nothing_and_values_kill(tmp_path):
    seen = {v["test"].split("::")[1]: v for v in verdicts(tmp_path)}
    assert seen["test_fixture_error"]["verdict"] == "error"
    assert seen["test_fixture_error"]["phase"] == "setup"
    assert seen["test_crash"]["verdict"] == "error"
    assert "TypeError" in seen["test_crash"]["message"]
    assert seen["test_refused"]["verdict"] == "kill"
    # the run stops at the first kill: the later tests never ran
    assert "test_wrong_value" not in seen and "test_passes" not in seen


def raised(exc: BaseException) -> pytest.ExceptionInfo[BaseException]:
    try:
        raise exc
    except BaseException:
        return pytest.ExceptionInfo.from_current()


def test_assertions_pytest_failures_and_zjhvo_errors_kill_other_exceptions_do_not():
    sys.path.insert(0, str(ROOT))
    try:
        from tools.mutant_verdict import verdict_of
    finally:
        sys.path.remove(str(ROOT))
    from zjhvo.errors import LayoutError, SourceError

    try:
        pytest.fail("DID NOT RAISE")
    except BaseException:
        failed = pytest.ExceptionInfo.from_current()
    assert verdict_of(failed) == "kill"
    assert verdict_of(raised(AssertionError("1 != 2"))) == "kill"
    assert verdict_of(raised(LayoutError("refused"))) == "kill"
    assert verdict_of(raised(SourceError("refused"))) == "kill"
    for crash in (TypeError("x"), KeyError("x"), RuntimeError("actor died"), ImportError("x")):
        assert verdict_of(raised(crash)) == "error", crash


def test_under_xdist_workers_label_and_the_controller_writes(tmp_path):
    seen = verdicts(tmp_path, "-n", "2", "-k", "not refused and not wrong and not did_not")
    assert sorted((v["test"].split("::")[1], v["verdict"]) for v in seen) == [
        ("test_crash", "error"),
        ("test_fixture_error", "error"),
    ]
