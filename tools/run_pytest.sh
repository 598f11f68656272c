#!/usr/bin/env bash
# Runs pytest ("$@": the command; PYTEST_MARK: a marker expression) on the machine's cores
# with pytest-xdist when it is installed (PYTEST_JOBS workers, default the cores up to 4; 1:
# one process), a test file's tests on one worker so its module fixtures are built once.
# The tests marked mpi run afterwards in one process: their ranks busy-wait in MPI's
# collectives, and beside another worker on the same cores they ran 10-15 x slower.
# pytest exits 5 when it collects no test: that is a failure of the suite here (unless the
# other phase ran tests), reported as such with a clear line rather than a bare exit code.
jobs="${PYTEST_JOBS:-$(nproc 2>/dev/null || echo 1)}"
if ! [[ "$jobs" =~ ^[0-9]+$ ]] || [ "$jobs" -lt 1 ]; then
  echo "run_pytest: PYTEST_JOBS must be a whole number >= 1, got '$jobs'" >&2
  exit 2
fi
[ -z "${PYTEST_JOBS:-}" ] && [ "$jobs" -gt 4 ] && jobs=4
mark="${PYTEST_MARK:-}"
if [ "$jobs" -gt 1 ] && "$1" -c "import xdist" 2>/dev/null; then
  "$@" -n "$jobs" --dist loadfile -m "${mark:+($mark) and }not mpi"
  rc1=$?
  "$@" -m "${mark:+($mark) and }mpi"
  rc2=$?
  if [ "$rc1" -eq 5 ] && [ "$rc2" -eq 5 ]; then
    rc=5
  elif [ "$rc1" -ne 0 ] && [ "$rc1" -ne 5 ]; then
    rc=$rc1
  elif [ "$rc2" -ne 0 ] && [ "$rc2" -ne 5 ]; then
    rc=$rc2
  else
    rc=0
  fi
else
  if [ -n "$mark" ]; then "$@" -m "$mark"; else "$@"; fi
  rc=$?
fi
if [ "$rc" -eq 5 ]; then
  echo "run_pytest: no test was collected" >&2
  exit 1
fi
exit "$rc"
