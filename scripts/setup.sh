#!/usr/bin/env bash
# Idempotent set-up: .venv with Python 3.11, the pinned requirements, and the six LUDO packages
# installed editable (so `import ludo_sim` works and `ludo` is on .venv/bin). Re-running is cheap:
# a stamp records the hash of everything that decides the install.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv
STAMP="$VENV/.ludo-setup-stamp"
PKGS=(ludo_msgs_py ludo_sim ludo_perception ludo_policy ludo_bridge ludo_bringup)

inputs=(requirements.txt requirements-ray.txt scripts/setup.sh)
inputs+=(requirements-test.txt)  # Playwright for the report page's browser test
for p in "${PKGS[@]}"; do inputs+=("ros2_ws/src/$p/setup.py" "ros2_ws/src/$p/setup.cfg"); done
want=$(cat "${inputs[@]}" | sha256sum | cut -d' ' -f1)
# Debian's Chromium for the report page's browser test (quiet when present; skips when not root).
bash scripts/install-chromium.sh
if [[ -x "$VENV/bin/python" && -f "$STAMP" && "$(cat "$STAMP")" == "$want" ]]; then
  echo "setup: .venv is up to date"
  exit 0
fi

find_python() {
  for cand in python3.11 python3; do
    if command -v "$cand" >/dev/null 2>&1 && "$cand" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
      echo "$cand"; return 0
    fi
  done
  return 1
}
if ! PY=$(find_python); then
  echo "setup: Python 3.11 not found; installing it from Debian's packages" >&2
  apt-get update -qq && apt-get install -y -qq python3.11 python3.11-venv >/dev/null
  PY=$(find_python) || { echo "setup: ERROR: no Python 3.11 available (the ROS 2 Jazzy wheels need 3.11)" >&2; exit 1; }
fi

start=$(date +%s)
# A venv left half-made by an interrupted run (no pip yet) is made again, not reused.
if [[ -x "$VENV/bin/python" ]] && ! "$VENV/bin/python" -m pip --version >/dev/null 2>&1; then
  echo "setup: $VENV is incomplete (interrupted set-up?); recreating it"
  rm -rf "$VENV"
fi
# A full install is ~7 GB (torch's registry build brings its CUDA libraries) and pip unpacks its
# downloads in TMPDIR first: check both before starting, so a full disk fails here, clearly,
# instead of half-way through pip with a half-made venv.
NEED_GB=${LUDO_SETUP_NEED_GB:-10}
if [[ ! -f "$STAMP" ]]; then
  for dir in . "${TMPDIR:-/tmp}"; do
    free_gb=$(df -Pk "$dir" | awk 'NR==2 {printf "%d", $4 / 1048576}')
    if (( free_gb < NEED_GB )); then
      echo "setup: ERROR: $free_gb GB free on the disk of $(cd "$dir" && pwd) (df -h $dir);" \
        "a first install needs about $NEED_GB GB there (the venv and pip's unpacked downloads)." \
        "Free space on that disk (or point TMPDIR at a disk with room) and run again." >&2
      exit 1
    fi
  done
fi
[[ -x "$VENV/bin/python" ]] || "$PY" -m venv "$VENV"
# No pip cache: it would keep a second copy of every wheel (~4 GB) that no later run reads.
PIP=("$VENV/bin/python" -m pip install -q --no-cache-dir)
echo "setup: installing pinned requirements (torch is large; first run takes a few minutes)"
"${PIP[@]}" -r requirements.txt
"${PIP[@]}" -r requirements-test.txt  # Playwright (no browser download)
# Ray is optional for users (`ludo benchmark --ray`), but the test suite runs a real local Ray.
echo "setup: installing the Ray extra (requirements-ray.txt)"
"${PIP[@]}" -r requirements-ray.txt
echo "setup: installing LUDO packages (editable)"
args=()
for p in "${PKGS[@]}"; do args+=(-e "ros2_ws/src/$p"); done
"${PIP[@]}" --no-deps --no-build-isolation "${args[@]}"
echo "$want" > "$STAMP"
echo "setup: done in $(( $(date +%s) - start )) s; venv size $(du -sh "$VENV" | cut -f1)"
