# Two entry points for a fresh machine: `make demo` and `make test`.
# Each first installs the project into a local virtual environment (.venv), pinned
# by constraints.txt; the install is skipped when nothing it depends on changed.

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.hoi-installed
OUT    ?= demo-out

.PHONY: demo test install bench clean-demo reliability-doc

install: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -c constraints.txt -e '.[dev]'
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q -ra

demo: $(STAMP)
	OUT=$(OUT) bash scripts/demo.sh

# docs/reliability.md, rendered from what the reliability suite records (`make test` checks it)
reliability-doc: $(STAMP)
	$(PY) tests/reliability/make_doc.py

bench: $(STAMP)
	$(PY) benchmarks/mano_forward.py

clean-demo:
	rm -rf $(OUT)
