# The README's two set-up commands are `make demo` and `make test`; each creates the
# virtual environment on first use, so nothing else is needed on a fresh machine.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: test test-px4 demo bench lint venv clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check onboard tests bench
	$(BIN)/mypy
	seed=$${SEED:-$$(date +%s)}; echo "pytest: random order, seed $$seed (make test SEED=$$seed repeats it)"; $(BIN)/python -m pytest -q -rs -n 4 --dist loadgroup --random-order-seed=$$seed -m 'not realtime' && $(BIN)/python -m pytest -q --random-order-seed=$$seed -m realtime

# PX4 SITL tests, on the user's own PX4 build. PX4 listens on every interface, so they run
# in a private network namespace (unshare -n, loopback only), which needs root.
test-px4: $(STAMP)
	@test -n "$(ONBOARD_PX4_BUILD)" || { echo "test-px4: set ONBOARD_PX4_BUILD=/path/to/PX4-Autopilot/build/px4_sitl_default (README: Flying against PX4 SITL)" >&2; exit 2; }
	@test -x "$(ONBOARD_PX4_BUILD)/bin/px4" || { echo "test-px4: $(ONBOARD_PX4_BUILD)/bin/px4 not found: build PX4 with make px4_sitl_default first" >&2; exit 2; }
	@test "$$(id -u)" = 0 || { echo "test-px4: needs root for a private network namespace (unshare -n): sudo -E make test-px4" >&2; exit 2; }
	ONBOARD_PX4_BUILD="$(ONBOARD_PX4_BUILD)" unshare -n sh -c 'ip link set lo up && $(BIN)/python -m pytest -q -rs tests/px4 $(PYTEST_ARGS)'

demo: $(STAMP)
	$(BIN)/onboard demo

bench: $(STAMP)
	@for b in bench/*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

lint: $(STAMP)
	$(BIN)/ruff check onboard tests bench
	$(BIN)/mypy
	$(BIN)/ruff format --check onboard tests bench

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
