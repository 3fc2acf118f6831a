# Two commands do everything on a fresh machine: `make reproduce` and `make test`.
VENV := .venv
BIN := $(VENV)/bin

.PHONY: setup reproduce quick test bench clean

$(VENV)/.installed: pyproject.toml scripts/setup.sh
	bash scripts/setup.sh

setup: $(VENV)/.installed

reproduce: setup
	$(BIN)/prt-harness reproduce-paper

quick: setup
	$(BIN)/prt-harness reproduce-paper --quick --out reports/quick

test: setup
	$(BIN)/python -m pytest -q tests

bench: setup
	$(BIN)/prt-harness bench

clean:
	rm -rf .cache reports/latest reports/quick out
