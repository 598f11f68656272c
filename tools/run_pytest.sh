#!/usr/bin/env bash
# pytest exits 5 when it collects no test: that is a failure of the suite here,
# reported as such with a clear line rather than a bare exit code.
"$@"
rc=$?
if [ "$rc" -eq 5 ]; then
  echo "run_pytest: no test was collected" >&2
  exit 1
fi
exit "$rc"
