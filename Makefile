# navfuse: the two commands of the README are `make demo` and `make test`.
# Both depend on `setup`, which creates .venv, installs the package and the
# system libraries Open3D links against; it is a no-op when nothing changed.

VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.navfuse-setup
DEMO_OUT ?= out/demo

.PHONY: setup test demo bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml tools/setup.sh
	bash tools/setup.sh "$(VENV)"
	touch $(STAMP)

test: setup
	$(PY) -m pytest -q -n 2 --dist loadfile

demo: setup
	$(VENV)/bin/navfuse demo --out $(DEMO_OUT)

bench: setup
	$(PY) tools/bench_ingest.py --json docs/bench_ingest.json

clean:
	rm -rf out .pytest_cache
