# hexapod_control: common entry points.
#   make setup   create .venv and build the colcon install tree (idempotent)
#   make demo    run the demo (pass options with ARGS="...")
#   make test    run the test suite (this is what CI runs)
#   make bench   run the benchmarks (bench/run.py: the core; ros_loop.py: the ROS loop; startup.py)
#   make clean   remove build/, install/, log/ (keeps .venv); distclean also .venv and results/
SHELL := /bin/bash
.DEFAULT_GOAL := help
ARGS ?=
ENV := source scripts/env.sh &&

.PHONY: help setup demo test bench clean distclean

help:
	@sed -n '2,7s/^#//p' Makefile

setup:
	@bash scripts/setup.sh

demo: setup
	@$(ENV) python -m hexapod_control.tools.demo $(ARGS)

test: setup
	@bash scripts/test.sh $(ARGS)

bench: setup
	@$(ENV) python bench/run.py $(ARGS) && python bench/ros_loop.py && python bench/composed.py && python bench/startup.py

clean:
	rm -rf build install log .pytest_cache
	find . -path ./.venv -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf .venv results
