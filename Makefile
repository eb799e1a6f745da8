# AVPLUG — `make demo`, `make test`, `make bench`. Every target creates .venv on first use (scripts/bootstrap.sh).
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
SCENE ?= tabletop
TARGET ?= a19_bulb
TIER ?= 1
SEED ?= 0
POLICY ?= avplug
# LIVE=1: also serve the Foxglove live view (avplug_live, ws://127.0.0.1:8765; LIVE_PORT=N for another port)
# TARGET=mug|cracker_box|mustard_bottle: another known target; SIM_TIME=1: the graph on simulated time (/clock)
LIVE ?=
LIVE_PORT ?=
SIM_TIME ?=
# SENSING=realistic: the structured-light sensor model (the grasp planner gets its near limit); ARM=fetch: Fetch IK
SENSING ?= ideal
ARM ?= floating
BENCH_OUT ?= bench_out
# the 25 slowest tests are listed after the summary: where the suite's time goes, on every CI run
PYTEST_ARGS ?= --durations=25

.PHONY: venv test test-unit demo bench colcon clean

venv:
	@bash scripts/bootstrap.sh

# Full suite: unit + rclpy integration + bag replay. pytest exit 5 ("no tests collected") is a failure here.
# TEST_WORKERS pytest-xdist processes, one test file each at a time (module fixtures stay in one process; the
# shutdown stress test's executables spread over the workers), the longest first (test/conftest.py); each worker
# reserves a ROS domain of its own. Much of the suite waits on node processes and DDS, so two workers on two cores
# overlap those waits. TEST_WORKERS=0: one process.
TEST_WORKERS ?= 2
# The suite writes bytecode (__pycache__/, git-ignored) even where the shell sets PYTHONDONTWRITEBYTECODE, as this
# machine's shells do: it starts ~450 interpreters, and each would otherwise compile every project module it imports
# from source again (0.2-0.4 s of CPU per node start), and each xdist worker would rewrite every test module's
# asserts again (collection 4 s instead of 8 s).
test: venv
	@PYTHONDONTWRITEBYTECODE= $(PY) -m pytest test $(if $(filter-out 0,$(TEST_WORKERS)),-n $(TEST_WORKERS) --dist loadgroup --no-loadscope-reorder) $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests — that is a failure" >&2; exit 1; fi; exit $$rc

demo: venv
	@bash ros_ws/run_graph.sh --scene $(SCENE) --tier $(TIER) --seed $(SEED) --policy $(POLICY) --target $(TARGET) \
	  --sensing $(SENSING) --arm $(ARM) \
	  $(if $(filter 1,$(LIVE)),--live $(if $(LIVE_PORT),--live-port $(LIVE_PORT))) $(if $(filter 1,$(SIM_TIME)),--use-sim-time)

bench: venv
	@$(VENV)/bin/avplug-bench rollouts --scene all --tier all --policy all --rollouts 6 --seed 0 --jobs 2 --out $(BENCH_OUT)

colcon: venv
	@cd ros_ws && ../$(VENV)/bin/colcon build --symlink-install

clean:
	rm -rf ros_ws/build ros_ws/install ros_ws/log $(BENCH_OUT)
