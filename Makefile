# LUDO: two commands for a fresh machine — `make demo` and `make test`. Both set up first.
VENV   := .venv
ROSENV := scripts/ros-env
PYTEST_ARGS ?=

.PHONY: setup test test-fast lint demo doctor clean

setup:
	@bash scripts/setup.sh

# The lint gate (ruff, line length 99) runs before the tests: a lint failure fails `make test`.
test: setup lint
	@$(ROSENV) bash scripts/run-tests.sh $(PYTEST_ARGS)

# The fast tier only (<= 60 s on 2 cores): the unit and in-process tests. Each test is in one
# of three tiers: `slow` (end to end), `integration` (trains, builds worlds or caches, starts
# ROS/DDS or subprocesses, flies in real time: the list is in the root conftest.py), or the fast
# tier (neither); `make test` runs all three. Both targets run two xdist workers on the 2 cores
# (scripts/run-tests.sh says why; LUDO_TEST_WORKERS=0 runs in one process).
test-fast: setup
	@$(ROSENV) bash scripts/run-tests.sh -m "not slow and not integration" $(PYTEST_ARGS)

# ruff check + ruff format --check (pyproject.toml). scripts/lint.sh --fix PATH formats and fixes.
lint: setup
	@bash scripts/lint.sh

# DEMO_ARGS: options of `ludo demo`, e.g. make demo DEMO_ARGS="--data /tmp/w --artifacts /tmp/a"
DEMO_ARGS ?=
demo: setup
	@$(ROSENV) $(VENV)/bin/ludo demo $(DEMO_ARGS)

doctor: setup
	@$(ROSENV) $(VENV)/bin/ludo doctor

clean:
	rm -rf $(VENV) build install log .pytest_cache
