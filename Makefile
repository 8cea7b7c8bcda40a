# The README's two commands. Each target builds .venv on first use and reinstalls the project
# whenever pyproject.toml or constraints.txt (the exact versions) changes, so a fresh clone needs
# nothing but python3 and pip.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
export SDL_VIDEODRIVER ?= dummy
export SDL_AUDIODRIVER ?= dummy
export PYGAME_HIDE_SUPPORT_PROMPT := 1
export MPLBACKEND := Agg

.PHONY: demo test test-slow bench fuzz policy venv clean

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -c constraints.txt -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/parkpilot demo --out demo_out

# From nothing to a checkpoint on this machine: collect, pretrain, train, ship, evaluate, report
# (parkpilot/pipeline.py). Run it again after a kill: finished stages are kept. POLICY_OUT/report.md is the result.
POLICY_OUT ?= runs/policy
policy: $(STAMP)
	$(VENV)/bin/parkpilot pipeline --config configs/pipeline.toml --out $(POLICY_OUT)

# First the safety package alone, with 100 % branch coverage enforced (fast; coverage data kept in .venv),
# then the rest of the suite without coverage, in TEST_WORKERS processes (pytest-xdist; a test file stays in
# one process, so its module fixtures are built once and its tests run in file order).
TEST_WORKERS ?= 2
SAFETY_TESTS := tests/test_supervisor*.py tests/test_safety*.py
test: $(STAMP)
	COVERAGE_FILE=$(VENV)/.coverage $(PY) -m pytest -q -p no:cacheprovider $(SAFETY_TESTS) \
	  --cov=parkpilot.safety --cov-branch --cov-report=term-missing --cov-fail-under=100
	$(PY) -m pytest -q -p no:cacheprovider -m "not slow" -n $(TEST_WORKERS) --dist loadfile \
	  $(addprefix --ignore-glob=,$(SAFETY_TESTS))

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

# The fuzz harness at length (`make test` runs it briefly): the seeded corpus of damaged recordings,
# scenes, CLI arguments and output paths (tests/fuzz/harness.py), then the hypothesis properties.
FUZZ_CASES ?= 1200
fuzz: $(STAMP)
	$(PY) -m tests.fuzz.harness --cases $(FUZZ_CASES) --seed $${FUZZ_SEED:-0}
	HYPOTHESIS_PROFILE=fuzz $(PY) -m pytest -q -p no:cacheprovider tests/fuzz -k "not corpus"

bench: $(STAMP)
	for b in benchmarks/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) demo_out .pytest_cache
