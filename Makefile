# dvl-deeponet: `make help` lists the targets.
PYTHON ?= python
ARGS ?=

.PHONY: help install test test-all lint train ls ui study report reproduce loto bench floor server
STUDIES := beam_recovery cross_validation window_ablation noise_resilient dvl_only
LAUNCHER ?= hydra/launcher=joblib
# make reproduce: each study's jobs in turn, two studies at a time (e.g. REPRODUCE_LAUNCHER=hydra/launcher=slurm)
REPRODUCE_LAUNCHER ?= hydra/launcher=basic
# make server: where it listens (e.g. make server PORT=5001, or HOST=0.0.0.0 for runs on other machines) and where
# it keeps the runs and their artifacts. `:=`, not `?=`: a HOST or PORT set in the environment is not taken.
HOST := 127.0.0.1
PORT := 5000
SERVER_DB := mlflow-server.db
SERVER_ARTIFACTS := mlartifacts

help:  ## list the targets
	@grep -E '^[a-z-]+:.*##' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  %-10s %s\n", $$1, $$2}'

install:  ## editable install with the dev tools (pytest, ruff)
	$(PYTHON) -m pip install -e ".[dev]"

test:  ## the fast tests (data: env DVL_DEEPONET_DATA, else ../shared/akit, else the download cache)
	$(PYTHON) -m pytest -q

test-all:  ## every test: the fast set and the end-to-end one (processes, multiruns, stores, servers)
	$(PYTHON) -m pytest -q -m ""

lint:  ## ruff
	$(PYTHON) -m ruff check .

train:  ## one run; pass overrides as ARGS="variant=III split=S2"
	$(PYTHON) -m dvl_deeponet.run $(ARGS)

ls:  ## least squares on the chosen split/variant (ARGS as for train)
	$(PYTHON) -m dvl_deeponet.run model=ls $(ARGS)

# The server's job runner (MLflow's GenAI jobs, eight processes) is off: nothing here uses it.
server:  ## MLflow tracking server (SQLite, served artifacts) on 127.0.0.1:5000; runs: logger.mlflow.tracking_uri=http://127.0.0.1:5000
	MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false mlflow server --backend-store-uri sqlite:///$(SERVER_DB) \
		--serve-artifacts --artifacts-destination ./$(SERVER_ARTIFACTS) --host $(HOST) --port $(PORT)

# One worker and no job runner: a local UI for one user (mlflow ui's defaults start four workers and MLflow's
# GenAI job runner with its consumers, 16 processes and 3.6 GB).
ui:  ## the MLflow UI on the local store mlflow.db (http://127.0.0.1:5000; each run prints its links)
	@echo "The experiments, in MLflow's model-training mode: http://$(HOST):$(PORT)/#/experiments?workflowType=machine_learning"
	MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false mlflow ui --backend-store-uri sqlite:///mlflow.db --workers 1 \
		--host $(HOST) --port $(PORT)

study:  ## one paper study as a parallel multirun: make study STUDY=window_ablation [ARGS="seeds=3"]
	$(PYTHON) -m dvl_deeponet.run -m experiment=$(STUDY) $(LAUNCHER) $(ARGS)

report:  ## the paper's tables and figures from the MLflow runs (ARGS="study=noise_resilient")
	$(PYTHON) -m dvl_deeponet.report $(ARGS)

# Two studies at a time, their jobs one after another: two processes on the two cores, and no core idle
# while a study waits for its last long job (a MissBeamNet or BeamsNetV1 seed, which cannot be vectorized).
# Four processes on two cores (two studies on two-job pools) measured slower: each ran 3.5x its time alone.
# The studies with those long jobs start first.
reproduce:  ## every study of the paper (5 seeds), then the report
	$(MAKE) -f $(firstword $(MAKEFILE_LIST)) -j2 --no-print-directory $(addprefix study-,$(STUDIES)) \
		LAUNCHER="$(REPRODUCE_LAUNCHER)"
	$(PYTHON) -m dvl_deeponet.report study=all

study-%:
	$(PYTHON) -m dvl_deeponet.run -m experiment=$* $(LAUNCHER) $(ARGS)

# Not in reproduce's STUDIES: 13 folds x (LS + KF + 7 learned x 5 seeds), 481 runs, hours on 2 cores (experiments/README.md).
loto:  ## leave-one-trajectory-out (13 folds, variant I; ARGS="variant=I,II,III"), then its report
	$(PYTHON) -m dvl_deeponet.run -m experiment=loto $(LAUNCHER) $(ARGS)
	$(PYTHON) -m dvl_deeponet.report study=loto

bench:  ## framework overhead against a plain PyTorch loop
	$(PYTHON) experiments/bench_overhead.py

floor:  ## the training compute of make reproduce's studies without the framework: its least wall time here
	$(PYTHON) experiments/bench_floor.py
