# The two commands: `make demo` (set up, run the main job) and `make test test-slow` (set up, run every test).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
TSTAMP := $(VENV)/.installed-test

.PHONY: demo test test-slow test-manual sysdeps browser bench clean

# pycddlib (pypoman's vertex enumeration) builds against Debian's cddlib and GMP headers.
sysdeps:
	@if [ ! -f /usr/include/cddlib/setoper.h ] || [ ! -f /usr/include/gmp.h ]; then \
	  if command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ]; then \
	    echo "installing libcdd-dev libgmp-dev (apt)"; \
	    (apt-get install -y -q libcdd-dev libgmp-dev >/dev/null 2>&1 || \
	     (apt-get update -q >/dev/null && apt-get install -y -q libcdd-dev libgmp-dev >/dev/null)); \
	  else \
	    echo "need libcdd-dev and libgmp-dev (e.g. sudo apt-get install libcdd-dev libgmp-dev)"; exit 1; \
	  fi; \
	fi

# The browser tests drive Debian's Chromium (Playwright cannot download browsers here).
browser:
	@if ! command -v chromium >/dev/null; then \
	  if command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ]; then \
	    echo "installing chromium (apt)"; \
	    (apt-get install -y -q chromium >/dev/null 2>&1 || \
	     (apt-get update -q >/dev/null && apt-get install -y -q chromium >/dev/null)); \
	  else \
	    echo "the browser tests need Debian's chromium (sudo apt-get install chromium)"; exit 1; \
	  fi; \
	fi

$(STAMP): pyproject.toml | sysdeps
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e .
	touch $@

$(TSTAMP): $(STAMP)
	$(PY) -m pip install -q -e '.[test]'
	touch $@

demo: $(STAMP)
	$(VENV)/bin/vitl viz --scene acc

# Two stages: `make test` runs every test but the few marked slow (minutes each: scenes whose one
# verification is long, the strategy on untuned ARCH-COMP instances) on two processes; `make
# test-slow` runs those. CI (.ci/run) and the README's second command run both: `make test test-slow`.
PYTEST := $(PY) -m pytest -q -n 2 --dist worksteal

test: $(TSTAMP) | browser
	$(PYTEST) -m "not slow and not manual"

# the slow stage groups the tests that share one long computation onto one worker (a session
# fixture such as tests/conftest.py's dp_more_repair then runs once, not once a worker)
test-slow: $(TSTAMP) | browser
	$(PY) -m pytest -q -n 2 --dist loadgroup -m "slow and not manual"

# the longest checks (a quarter of an hour and more each), run by hand: not part of CI
test-manual: $(TSTAMP) | browser
	$(PYTEST) -m manual

bench: $(STAMP)
	$(PY) benchmarks/bench_acc.py

clean:
	rm -rf $(VENV) build *.egg-info
