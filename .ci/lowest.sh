#!/usr/bin/env bash
# The lowest-versions run: a fresh virtual environment with every direct dependency at the lower
# bound pyproject.toml promises (.ci/constraints-lowest.txt), then the suite on it, and ruff (whose
# findings do not depend on the environment). Exits non-zero if the install, a test or ruff fails;
# pytest's exit code 5 ("no tests collected", e.g. for a subset given as arguments) is not a failure.
# Arguments go to pytest. LOWEST_VENV=DIR puts the environment there (created anew each run, and
# kept); by default it lives in a temporary folder removed at the end. LOWEST_PHASE=install only
# creates and installs it (in LOWEST_VENV), LOWEST_PHASE=test only tests in it (an environment
# an install phase made): .ci/run installs while its first step's tests run. Python 3.11: the only torch at
# hand is the CPU wheel of 2.13.0 for CPython 3.11 (a plain `pip install torch` of another release
# is a multi-GB CUDA download).
set -uo pipefail
cd "$(dirname "$0")/.."

PYTHON="${LOWEST_PYTHON:-python3}"
phase="${LOWEST_PHASE:-all}"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
if [ "$phase" != all ] && [ -z "${LOWEST_VENV:-}" ]; then
    echo "LOWEST_PHASE=$phase needs LOWEST_VENV=DIR" >&2
    exit 2
fi
if [ -n "${LOWEST_VENV:-}" ]; then
    venv="$LOWEST_VENV"
    [ "$phase" = test ] || rm -rf "$venv"
else
    venv="$tmp/venv"
fi
export PIP_DISABLE_PIP_VERSION_CHECK=1
# Hypothesis' example database of its own: hypothesis 6.80 replaying the examples a newer
# hypothesis saved in .hypothesis/ (by .ci/run in the same tree) fails health checks
# ("Examples routinely exceeded the max allowable size"); with a fresh one it passes
export HYPOTHESIS_STORAGE_DIRECTORY="$tmp/hypothesis"

py="$venv/bin/python"
if [ "$phase" != test ]; then
echo "== fresh venv at $venv ($("$PYTHON" --version 2>&1))"
"$PYTHON" -m venv "$venv" || exit 1

echo "== install at the lower bounds (.ci/constraints-lowest.txt)"
# eval is included: evo installs with numpy 1.24, and brings scipy, which tests/test_exact.py needs
# (this machine's pip names local package folders that lack most packages: those lines are noise)
"$py" -m pip install -q -c .ci/constraints-lowest.txt torch==2.13.0 -e ".[test,eval]" hatchling 2>&1 \
    | grep -v "^WARNING: Location 'file:"
[ "${PIPESTATUS[0]}" -eq 0 ] || exit 1
echo "   installed in ${SECONDS} s"

echo "== direct dependencies"
names="$(grep -oE '^[A-Za-z0-9_.-]+==' .ci/constraints-lowest.txt | tr -d '=' | tr '\n' '|')"
"$py" -m pip list 2>/dev/null | grep -iE "^(${names%|}) " || exit 1
"$py" -m pip check || exit 1
fi
[ "$phase" = install ] && exit 0
[ -x "$py" ] || { echo "no environment at $venv: run LOWEST_PHASE=install first" >&2; exit 1; }

echo "== pytest"
# Not covered by this run, each with its reason:
#  - tests/test_ray.py: the ray extra is not installed here (it allows one minor, ray 2.60, which
#    .ci/run installs and tests)
#  - tests/test_view.py, tests/test_view_numbers.py: the view extra is not installed here (it
#    allows one minor, rerun-sdk 0.41, which .ci/run installs and tests)
#  - tests/test_crash_safety.py: it kills zjhvo's writers at every step and checks what they
#    leave (temporary files, renames, locks, healing: zjhvo's and the standard library's code,
#    the same at any version of the dependencies); 150 s, the longest module after Ray, it
#    would keep this run past .ci/run's 20-minute budget; .ci/run's first step runs it
#  - tests/test_remote.py: the s3 extra is not installed here (s3fs allows its newest calendar
#    releases, which .ci/run installs and tests; it would skip)
#  - tests/test_resume.py: the sampler's resumption is zjhvo's own integer arithmetic (numpy's
#    permutation, the same at any version); .ci/run's first step runs it, and this run's budget
#    has no room left
# Every other test that needs a missing extra skips, saying why.
"$py" -m pytest -q -n auto -p no:cacheprovider \
    --ignore=tests/test_ray.py \
    --ignore=tests/test_remote.py \
    --ignore=tests/test_resume.py \
    --ignore=tests/test_view.py \
    --ignore=tests/test_view_numbers.py \
    --ignore=tests/test_crash_safety.py \
    "$@"
rc=$?
if [ "$rc" -eq 5 ]; then rc=0; fi
echo "   ${SECONDS} s since the start"

lint=0
echo "== ruff check (ruff at its lower bound)"; "$py" -m ruff check . || lint=1
echo "== ruff format --check"; "$py" -m ruff format --check . || lint=1
if [ "$rc" -eq 0 ] && [ "$lint" -ne 0 ]; then rc=1; fi
echo "== lowest-versions run: exit $rc after ${SECONDS} s"
exit "$rc"
