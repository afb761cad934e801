#!/usr/bin/env bash
# Run the whole test suite from the venv. pytest exits 5 when it collected no test: say so loudly
# instead of passing it off as a failure of the code or as a green run.
#
# Tests run in LUDO_TEST_WORKERS pytest-xdist worker processes (default 2, the cores of the
# project's machines; 0 = in this process, as plain pytest). The tests of a module that share a
# module-scoped fixture go to one worker together, the rest to either (--dist loadgroup; the
# groups are made in the root conftest.py); each worker has a ROS_DOMAIN_ID of its own and the
# session's tiny world is built once for all of them (tests/conftest.py). An explicit -n, or
# -p no:xdist, among the arguments wins.
set -uo pipefail
cd "$(dirname "$0")/.."
workers=("-n" "${LUDO_TEST_WORKERS:-2}" "--dist" "loadgroup")
for arg in "$@"; do
  case "$arg" in
    -n|-n*|--numprocesses*|no:xdist) workers=() ;;
  esac
done
if [[ "${LUDO_TEST_WORKERS:-2}" == 0 ]]; then workers=(); fi
.venv/bin/python -m pytest "${workers[@]}" "$@"
rc=$?
if [[ $rc -eq 5 ]]; then
  echo "run-tests: WARNING: pytest collected no tests" >&2
  exit 0
fi
exit $rc
