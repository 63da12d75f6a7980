# Two entry points, each sets up a virtual environment from the project's own files first.
#   make bench   -> installs, then runs the whole benchmark (python -m bench run --all)
#   make test    -> installs, then runs the regression check and the test suite
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: setup test bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)

setup: $(BIN)/python
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[test,ray]'

# the regression check (quick profile vs results/baseline) first, then the tests, whose summary
# line closes the output
test: setup
	$(BIN)/python -m bench check
	$(BIN)/python -m pytest -q -n 2

bench: setup
	$(BIN)/python -m bench run --all

clean:
	rm -rf $(VENV) *.egg-info
