# Two commands for a new user: `make demo` and `make test`.
# Both create .venv with python3 -m venv when missing and (re)install the
# project editable with its test extra whenever pyproject.toml changes.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: demo test soak bench clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,plot]'
	@touch $(STAMP)

demo: $(STAMP)
	@mkdir -p out
	$(VENV)/bin/gimbalctl check trajectories/lock-pass.csv
	$(VENV)/bin/gimbalctl play trajectories/lock-pass.csv --record out/demo.csv --plot out/demo.png

test: $(STAMP)
	$(PY) -m pytest -q -p no:cacheprovider

# not in CI: the goal-limit property (tests/test_limits_props.py) over many more random trajectories
# (SOAK_EXAMPLES of them, longer segments too); several minutes on 2 cores
SOAK_EXAMPLES ?= 1500
soak: $(STAMP)
	GIMBALCTL_LIMIT_EXAMPLES=$(SOAK_EXAMPLES) $(PY) -m pytest -q -p no:cacheprovider \
		tests/test_limits_props.py --hypothesis-show-statistics

bench: $(STAMP)
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache
