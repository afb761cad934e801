#!/usr/bin/env bash
# Lint gate: ruff (settings in pyproject.toml: line length 99, rules E, F, W, I) and ruff's
# formatter. Exit 0 when clean, 1 when something is found, 2 on a usage error.
#   scripts/lint.sh [PATH...]         check (default: the whole tree)
#   scripts/lint.sh --fix [PATH...]   format and apply ruff's safe fixes, then check; what is
#                                     left (a comment, docstring or string over 99) is for a person
set -uo pipefail
cd "$(dirname "$0")/.."
RUFF=.venv/bin/ruff
if [[ ! -x $RUFF ]]; then
  echo "lint: $RUFF not found; run 'make setup' (ruff is pinned in requirements.txt)" >&2
  exit 2
fi
fix=0
if [[ ${1:-} == --fix ]]; then fix=1; shift; fi
if [[ ${1:-} == -* ]]; then
  echo "lint: unknown option $1 (usage: scripts/lint.sh [--fix] [PATH...])" >&2
  exit 2
fi
paths=("$@")
[[ ${#paths[@]} -gt 0 ]] || paths=(.)

if [[ $fix -eq 1 ]]; then
  "$RUFF" format -q "${paths[@]}" || exit 2
  "$RUFF" check -q --fix --exit-zero "${paths[@]}"
  "$RUFF" check --output-format concise "${paths[@]}" && "$RUFF" format --check -q "${paths[@]}"
  exit $?
fi
rc=0
"$RUFF" check --output-format concise "${paths[@]}" || rc=1
"$RUFF" format --check "${paths[@]}" || rc=1
if [[ $rc -ne 0 ]]; then
  echo "lint: FAILED (scripts/lint.sh --fix PATH fixes what a tool can)" >&2
fi
exit $rc
