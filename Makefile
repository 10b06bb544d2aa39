# `make demo` and `make test` each create .venv when it is missing.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
OUT ?= out/demo
PRESET ?= layer-to-layer-32
# The demo mesh, coarser than the defaults (sizes in smallest section radii: 0.05 for this
# preset), keeps `make demo` to a few minutes; see docs/mesh.md.
MESH_OPTS ?= --size 4 --envelope 0.1

.PHONY: demo test test-all bench lint clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,plot]'
	touch $(STAMP)

demo: $(STAMP)
	mkdir -p $(dir $(OUT))
	$(VENV)/bin/jaxweave show $(PRESET) --out $(OUT)
	$(VENV)/bin/jaxweave mesh $(PRESET) --out $(OUT) --threads 0 $(MESH_OPTS)

test: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

test-all: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) benchmarks/bench_queries.py

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests studies benchmarks

clean:
	rm -rf $(VENV) out .pytest_cache
