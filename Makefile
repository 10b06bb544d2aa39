# `make demo` and `make test` each create .venv when it is missing.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
OUT ?= out/demo
PRESET ?= layer-to-layer-32
# The demo's tetrahedral mesh: the same interlock by the default route (gmsh on the surface
# stage's conforming surface, periodic node for node; fTetWild where gmsh refuses) on the coarse
# surface (ns 2, levels 0: about 260k tets, q min 0.200, every yarn's volume exact, docs/mesh.md);
# at the surface stage's defaults (ns 3, levels 1) this preset takes 2.3M tets. Another preset:
# `make demo MESH_PRESET=plain MESH_OPTS=`.
MESH_PRESET ?= $(PRESET)
MESH_OPTS ?= --surface-ns 2 --surface-levels 0

.PHONY: demo test test-optimised test-contract test-all bench lint docs clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,plot]'
	touch $(STAMP)

demo: $(STAMP)
	mkdir -p $(dir $(OUT))
	$(VENV)/bin/jaxweave show $(PRESET) --out $(OUT)
	$(VENV)/bin/jaxweave geometry $(PRESET) --out $(OUT)/contact-free
	$(VENV)/bin/jaxweave mesh $(MESH_PRESET) --out $(OUT)/mesh-$(MESH_PRESET) --threads 0 $(MESH_OPTS)
	@echo ""
	@echo "make demo wrote (mesh: rve.vtu / rve.inp / rve.msh; report: report.json; pictures: *.png):"
	@find $(abspath $(OUT)) -maxdepth 2 -type f \( -name '*.png' -o -name '*.vtu' -o -name '*.inp' \
		-o -name '*.msh' -o -name '*.json' \) | sort | sed 's/^/  /'

# Two pytest-xdist workers, one test file (or group of files, tests/conftest.py) each at a time
# (module fixtures stay in one worker), in the order of tests/conftest.py (heaviest first): the suite is bound by single-threaded XLA
# compiles, so two workers use both cores. Its compiles are LLVM -O0 (tests/conftest.py);
# `make test-optimised` runs the same tests at XLA's own level, as the command line runs.
test: $(STAMP)
	$(PY) -m pytest -q -m "not slow and not contract" -n 2 --dist loadgroup --no-loadscope-reorder

test-optimised: $(STAMP)
	JAXWEAVE_TEST_OPT=default $(PY) -m pytest -q -m "not slow and not contract" -n 2 --dist loadgroup --no-loadscope-reorder

# The contract of the stages (CI runs it after `make test`): the projection against brute force
# on every preset (10,000 points each), four presets made contact-free and checked by dense
# sampling, master/slave contacts, the smooth variant's gradients, plain and orthogonal meshed and checked.
# A few long tests: spread test by test over the two workers. Compiled at XLA's own level (the
# command line's), where make test's are -O0 (tests/conftest.py).
test-contract: $(STAMP)
	JAXWEAVE_TEST_OPT=default $(PY) -m pytest -q -m contract -n 2 --dist load

test-all: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadgroup --no-loadscope-reorder

bench: $(STAMP)
	$(PY) benchmarks/bench_queries.py

# The generated reference pages (the tests check that they are up to date).
docs: $(STAMP)
	$(PY) docs/make_cli_reference.py
	$(PY) docs/make_config_reference.py
	$(PY) docs/make_api_reference.py

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests studies benchmarks

clean:
	rm -rf $(VENV) out .pytest_cache
