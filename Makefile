# Two commands a new user needs: `make demo` and `make test`. Both set up .venv first.
SHELL := /bin/bash
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
EXTRAS ?= llm,trainer,surrogate,macbf,dev

.PHONY: demo test fuzz lint bench bench-heuristic bench-recommend bench-llm bench-train bench-surrogate bench-macbf compose-tool clean help

help:
	@echo "make demo   - start the oracle (heuristic driver), drive one highway-env episode, print the table"
	@echo "make test   - run the whole test suite"
	@echo "make lint   - ruff and mypy"
	@echo "make bench  - every benchmark of benchmarks/ (about 45 min; figures go to BENCHMARKS.md)"

$(STAMP): pyproject.toml scripts/install.sh
	@test -n "$(PYTHON)" || { echo "Python 3.11 not found: install it or set PYTHON=..."; exit 1; }
	# The same script the Dockerfile runs; torch==2.13.0 first (the CPU build on this disk).
	PYTHON=$(PYTHON) sh scripts/install.sh $(VENV) '$(EXTRAS)' editable
	touch $(STAMP)

# docker-compose (Debian's package) validates docker-compose.yml in the tests; no engine needed.
compose-tool:
	@command -v docker-compose >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing Debian's docker-compose to validate docker-compose.yml"; \
	    (apt-get install -y -qq --no-install-recommends docker-compose >/dev/null 2>&1 || \
	     (apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq --no-install-recommends docker-compose >/dev/null 2>&1)) || \
	    echo "could not install docker-compose; the compose test will say so"; \
	  else echo "docker-compose missing and cannot be installed here; the compose test will say so"; fi; }

test: $(STAMP) compose-tool
	$(BIN)/python -m pytest

# The schema fuzzing of tests/test_fuzz.py with 500 examples per operation (CI runs 25).
fuzz: $(STAMP)
	FUZZ_EXAMPLES=500 $(BIN)/python -m pytest tests/test_fuzz.py -v

demo: $(STAMP)
	$(BIN)/python -m trainer.demo

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

bench: bench-recommend bench-llm bench-train bench-heuristic bench-surrogate bench-macbf

bench-heuristic: $(STAMP)
	$(BIN)/python -m benchmarks.heuristic_driver

bench-recommend: $(STAMP)
	@command -v wrk >/dev/null 2>&1 || apt-get install -y -qq wrk >/dev/null 2>&1 || true
	$(BIN)/python -m benchmarks.recommend_throughput

bench-llm: $(STAMP)
	$(BIN)/python -m benchmarks.llm_budget

bench-train: $(STAMP)
	$(BIN)/python -m benchmarks.training_throughput

bench-surrogate: $(STAMP)
	@command -v wrk >/dev/null 2>&1 || apt-get install -y -qq wrk >/dev/null 2>&1 || true
	$(BIN)/python -m benchmarks.surrogate_throughput

bench-macbf: $(STAMP)
	$(BIN)/python -m benchmarks.macbf_bench

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache demo-output
