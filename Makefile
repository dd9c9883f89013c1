# The two commands a newcomer needs (see README):
#   make train  set up .venv, train on configs/smoke.yaml through the Ray backend (an embedded
#               local Ray, no cluster), evaluate it
#   make test   set up .venv, run the test suite and the linter
# .venv holds exactly requirements.lock (scripts/setup.sh); `make lock` refreshes it.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed
RUN ?= runs/smoke-$(shell date +%Y%m%d-%H%M%S)

.PHONY: setup lock train test test-fast lint bench

$(STAMP): requirements.lock pyproject.toml scripts/setup.sh
	bash scripts/setup.sh $(PYTHON)

setup: $(STAMP)

# Re-resolve requirements.lock with today's index, rebuild .venv from it, regenerate deploy/'s
# pins and run the suite; commit the new lock only when it passed (README, Dependencies).
lock:
	bash scripts/lock.sh $(PYTHON)

train: $(STAMP)
	$(VENV)/bin/tagrl train --backend ray --config configs/smoke.yaml --set run.out_dir=$(RUN)
	@for p in model random sweep; do \
	  $(VENV)/bin/tagrl eval --checkpoint $(RUN)/checkpoint.pt --policy $$p \
	    --set env.true_target=true || exit $$?; done

# -X faulthandler: a crash in the interpreter's exit, after the tests, prints every thread's stack
test: $(STAMP)
	$(VENV)/bin/python -X faulthandler -m pytest -q --durations=15
	$(VENV)/bin/ruff check .

# The edit-test loop: everything but the tests marked slow (other processes, Ray, Prometheus).
test-fast: $(STAMP)
	$(VENV)/bin/python -m pytest -q -m "not slow"

lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	$(VENV)/bin/python -m benchmarks.env_throughput
	$(VENV)/bin/python -m benchmarks.learning
	$(VENV)/bin/python -m benchmarks.memory
	$(VENV)/bin/python -m benchmarks.ray_throughput
	if command -v perf >/dev/null; then $(VENV)/bin/python -m benchmarks.preemption; \
	else echo "benchmarks.preemption skipped: no perf (apt-get install linux-perf)"; fi
	$(VENV)/bin/python -m benchmarks.grpc_latency
	$(VENV)/bin/python -m benchmarks.soak --minutes 10
	$(VENV)/bin/python -m benchmarks.soak --minutes 10 --chaos
