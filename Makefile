# pepper-coach: the two commands a newcomer runs are `make demo` and `make test`.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: all venv demo test bench soak clean system-deps

all: test

$(PY):
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) (qi has wheels for Python 3.10-3.12)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e ".[test,camera,eval]"
	@touch $(STAMP)

venv: $(STAMP)

# Debian packages the tests need: a headless Chromium for the tablet page test, openssl for the
# certificates of the TLS tests (the simulated NAOqi 2.9 robot's, the Zenoh PKI).
system-deps:
	@if ! command -v chromium >/dev/null 2>&1 || ! command -v openssl >/dev/null 2>&1; then \
		echo "installing Debian's chromium and openssl (tablet page and TLS tests)"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium openssl >/dev/null; \
	fi

demo: $(STAMP)
	$(VENV)/bin/coach demo --out out/demo

test: $(STAMP) system-deps
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) bench/bench_gwr.py
	$(PY) bench/bench_service.py
	$(PY) bench/bench_latency_ab.py
	$(PY) bench/bench_pose_path.py
	$(PY) bench/bench_scaling.py
	$(PY) bench/bench_pose.py
	$(PY) bench/bench_camera.py
	$(PY) bench/bench_record.py
	$(PY) bench/bench_phase.py
	$(PY) bench/bench_filter.py
	$(PY) bench/bench_glass.py

soak: $(STAMP)
	$(PY) bench/soak.py --minutes 10

clean:
	rm -rf $(VENV) out .pytest_cache
