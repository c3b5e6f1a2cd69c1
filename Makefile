# Two commands do all set-up on a fresh machine: `make run` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# the viewer's tests drive Debian's headless Chromium (coordinator/view/headless.py); the network
# faults' tests need iptables and iproute2 (ip, tc: coordinator/runtime/netns.py)
BROWSER_STAMP := $(VENV)/.chromium
SUDO := $(if $(filter 0,$(shell id -u)),,sudo)

.PHONY: run test test-fast clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

$(BROWSER_STAMP): | $(STAMP)
	@if [ ! -x /usr/bin/chromium ] || [ ! -x /usr/bin/chromedriver ] || [ ! -x /usr/sbin/iptables ] || \
	    [ ! -x /usr/sbin/tc ]; then \
		$(SUDO) apt-get update -q && \
		$(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium chromium-driver iptables iproute2; \
	fi
	touch $(BROWSER_STAMP)

# OUT=dir writes the run directory there (default: runs/<time>-paper-4.3/)
run: $(STAMP)
	$(BIN)/shoal run paper-4.3 $(if $(OUT),--out $(OUT),)

test: $(STAMP) $(BROWSER_STAMP)
	$(BIN)/ruff check .
	$(BIN)/pytest -q

test-fast: $(STAMP) $(BROWSER_STAMP)
	$(BIN)/pytest -q -m "not slow"

clean:
	rm -rf $(VENV) runs
