# One Makefile for people and CI. `make test` and `make demo` set up .venv first.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.setup-stamp

.PHONY: setup test lint unit system demo bench figures colcon clean

setup: $(STAMP)

$(STAMP): scripts/setup.sh requirements/constraints.txt requirements/runtime.txt requirements/dev.txt requirements/bench.txt ellipsoid_ros/setup.py ellipsoid_ros/pyproject.toml
	bash scripts/setup.sh
	touch $@

lint: $(STAMP)
	$(VENV)/bin/ruff check ellipsoid_ros tests bench examples
	$(VENV)/bin/ruff format --check ellipsoid_ros tests bench examples
	$(VENV)/bin/mypy

# The whole suite: pure core, conversions and nodes in-process, nodes as processes.
test: lint
	$(PY) -m pytest

unit: $(STAMP)
	$(PY) -m pytest tests/core tests/io

system: $(STAMP)
	$(PY) -m pytest tests/system

demo: $(STAMP)
	$(VENV)/bin/ellipsoid demo --scenario config/scenarios/paper_obstacle.yaml

bench: $(STAMP)
	$(PY) bench/run_all.py

# The README's figures: the paper's two cases and the 3-D example (paper method),
# the paper case and the gap with the constrained method.
figures: $(STAMP)
	for s in paper_no_obstacle paper_obstacle example_3d gap; do \
	  $(VENV)/bin/ellipsoid solve config/scenarios/$$s.yaml --out docs/figures/$$s || exit 1; \
	done
	$(VENV)/bin/ellipsoid solve config/scenarios/paper_obstacle.yaml --method constrained \
	  --out docs/figures/paper_obstacle_constrained

colcon: $(STAMP)
	cd ros2_ws && ../$(VENV)/bin/colcon build

clean:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log
