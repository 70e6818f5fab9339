# anfis-vo: `make help` lists the targets.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.DEFAULT_GOAL := help

help: ## Show this help
	@grep -E '^[a-zA-Z0-9_-]+:.*?## ' $(MAKEFILE_LIST) | awk 'BEGIN {FS = ":.*?## "}; {printf "  \033[36m%-10s\033[0m %s\n", $$1, $$2}'

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install torch==2.13.0
	$(PY) -m pip install -e '.[dev]'
	touch $(STAMP)

install: $(STAMP) ## Create the virtual environment and install the project

run: $(STAMP) ## Run the main job (generated drive -> VO -> ANFIS fusion -> metrics)
	$(PY) -m experiments.pipeline

table2: $(STAMP) ## Run the Table 2 sweep (MF type x MFs per input, 10-fold CV) and gather it
	$(PY) -m experiments.table2

evaluate: $(STAMP) ## Measure the fusion over drives x VO draws into results/ (about 25 min on 2 cores; resumable)
	$(PY) -m experiments.evaluate --jobs 2 --out results --update-readme README.md

ablation: $(STAMP) ## Ablate the fusion's inputs and rules into results/ablation.md
	$(PY) -m experiments.ablation --draws 2 --out results

robot: $(STAMP) ## Run the indoor-robot experiment
	$(PY) -m experiments.robot

test: $(STAMP) ## Run the whole test suite (one pytest-xdist worker per core, a module per worker)
	$(PY) -m pytest -n auto --dist loadscope

fuzz: $(STAMP) ## Fuzz the .fis and NMEA readers (100,000 mutated inputs each) and print the counts
	nice $(PY) -m tests.fuzz --fis 100000 --nmea 100000 --workers 2

bench: $(STAMP) ## Run the benchmarks and print their tables
	$(PY) -m bench

lint: $(STAMP) ## Lint and check formatting with ruff
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

clean: ## Remove caches and run outputs (keeps the virtual environment)
	rm -rf outputs multirun .cache .pytest_cache .ruff_cache bench/results
	find . -name __pycache__ -prune -exec rm -rf {} +

.PHONY: help install run table2 evaluate ablation robot test fuzz bench lint clean
