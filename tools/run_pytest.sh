#!/usr/bin/env bash
# Runs pytest ("$@": the command) on the machine's cores with pytest-xdist when it is
# installed (PYTEST_JOBS: the number of workers, default the cores up to 4; 1 runs in this
# process), a test file's tests on one worker so its module fixtures are built once.
# pytest exits 5 when it collects no test: that is a failure of the suite here, reported
# as such with a clear line rather than a bare exit code.
jobs="${PYTEST_JOBS:-$(nproc 2>/dev/null || echo 1)}"
if ! [[ "$jobs" =~ ^[0-9]+$ ]] || [ "$jobs" -lt 1 ]; then
  echo "run_pytest: PYTEST_JOBS must be a whole number >= 1, got '$jobs'" >&2
  exit 2
fi
[ -z "${PYTEST_JOBS:-}" ] && [ "$jobs" -gt 4 ] && jobs=4
args=("$@")
if [ "$jobs" -gt 1 ] && "$1" -c "import xdist" 2>/dev/null; then
  args=("$@" -n "$jobs" --dist loadfile)
fi
"${args[@]}"
rc=$?
if [ "$rc" -eq 5 ]; then
  echo "run_pytest: no test was collected" >&2
  exit 1
fi
exit "$rc"
