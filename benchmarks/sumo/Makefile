# The SUMO cross-check of eq. 1 (docs/capacity.md), from the repository root:
#   make -C benchmarks/sumo          # venv (once), grid, dynamic check, tables and figures
#   make -C benchmarks/sumo venv     # only the SUMO venv (benchmarks/sumo/.venv)
ROOT := ../..
PYTHON ?= $(ROOT)/.venv/bin/python

.PHONY: all venv

all:
	cd $(ROOT) && PYTHONPATH=src nice -n 10 $(abspath $(PYTHON)) benchmarks/sumo/run_all.py --out runs/sumo

venv:
	cd $(ROOT) && $(abspath $(PYTHON)) benchmarks/sumo/sumo_env.py
