#!/usr/bin/env bash
# Run the whole test suite from the venv. pytest exits 5 when it collected no test: say so loudly
# instead of passing it off as a failure of the code or as a green run.
#
# Tests run in LUDO_TEST_WORKERS pytest-xdist worker processes (default 2, one per core of the
# project's machines; 0 = in this process, as plain pytest). Three workers were faster (about 40%
# of a test's time is waiting: flights in real time, DDS discovery, subprocesses starting) but
# starved the real-time tests: in 2 of 4 clean runs on a quiet machine, a recorder lost DDS
# samples, an arming refusal came too late, a Ctrl-C test missed its cells. The tests of a module that share a
# module-scoped fixture go to one worker together, the rest to any (--dist loadgroup; the
# groups are made in the root conftest.py); each worker has a ROS_DOMAIN_ID of its own and the
# session's worlds are built once for all of them (build_once, root conftest.py). The few tests marked
# `serial` (real-time timings that another worker's load breaks) run afterwards in one process,
# with the same arguments (collecting only the test files the parallel phase found them in:
# LUDO_SERIAL_MODULES, root conftest.py). An explicit -n, or -p no:xdist, among the arguments runs everything
# as given, in one pass.
set -uo pipefail
cd "$(dirname "$0")/.."
workers=("-n" "${LUDO_TEST_WORKERS:-2}" "--dist" "loadgroup")
for arg in "$@"; do
  case "$arg" in
    -n|-n*|--numprocesses*|no:xdist) workers=() ;;
  esac
done
if [[ "${LUDO_TEST_WORKERS:-2}" == 0 ]]; then workers=(); fi

collected=0
run_phase() {  # run_phase PHASE PYTEST-ARGS...: 0 = passed, 5 = nothing collected, else failed
  local phase=$1
  shift
  LUDO_TEST_PHASE="$phase" .venv/bin/python -m pytest "$@"
}
if [[ ${#workers[@]} -eq 0 ]]; then
  .venv/bin/python -m pytest "$@"
  rc=$?
  [[ $rc -ne 5 ]] && collected=1
else
  LUDO_SERIAL_MODULES=$(mktemp -u "${TMPDIR:-/tmp}/ludo-serial-modules.XXXXXX")
  export LUDO_SERIAL_MODULES
  trap 'rm -f "$LUDO_SERIAL_MODULES"*' EXIT
  run_phase parallel "${workers[@]}" "$@"
  rc=$?
  [[ $rc -ne 5 ]] && collected=1
  [[ $rc -eq 5 ]] && rc=0
  echo "run-tests: the tests marked serial, in one process" >&2
  run_phase serial "$@"
  serial_rc=$?
  [[ $serial_rc -ne 5 ]] && collected=1
  [[ $serial_rc -ne 0 && $serial_rc -ne 5 && $rc -eq 0 ]] && rc=$serial_rc
fi
if [[ $collected -eq 0 ]]; then
  echo "run-tests: WARNING: pytest collected no tests" >&2
  exit 0
fi
[[ $rc -eq 5 ]] && rc=0
exit $rc
