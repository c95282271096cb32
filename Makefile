# Every target bootstraps .venv from nothing (Python >= 3.12 required).
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO := data/demo
export DVC_NO_ANALYTICS := 1

.PHONY: setup test test-slow bench evidence demo clean

$(STAMP): pyproject.toml scripts/bootstrap.sh
	@bash scripts/bootstrap.sh $(VENV)
	@touch $(STAMP)

setup: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

bench: $(STAMP)
	$(BIN)/python benchmarks/collect.py
	$(BIN)/python benchmarks/segment.py
	$(BIN)/python benchmarks/memory.py
	$(BIN)/python benchmarks/pretrain.py

evidence: $(STAMP)  # the selector's learning evidence, about 30 minutes on 2 cores
	bash benchmarks/pretrain_evidence.sh

demo: $(STAMP)
	$(BIN)/ftd collect --config stages/collect.yaml --out $(DEMO)/walker_walk --episodes 4 --steps 100 --workers 2 --overwrite
	$(BIN)/ftd show $(DEMO)/walker_walk --out $(DEMO)/show.png
	$(BIN)/ftd segment $(DEMO)/walker_walk --workers 2 --quiet
	$(BIN)/ftd focus-report $(DEMO)/walker_walk --json $(DEMO)/focus.json
	$(BIN)/ftd show $(DEMO)/walker_walk --segments felzenszwalb --frames 5 --out $(DEMO)/segments.png

clean:
	rm -rf $(DEMO) .pytest_cache
