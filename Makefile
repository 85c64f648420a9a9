# retrocam: `make run` runs the daemon on its embedded default (fake cameras
# replaying fakes/); `make test` runs lint, type checks and the test suite.
# Both create or reuse a virtual environment in .venv.

PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# The suite exercises the camera SDKs for real, so it installs them; where a wheel
# does not exist for the platform, `make test EXTRAS=dev` runs without them.
EXTRAS ?= dev,realsense,kinect2,zenoh,foxglove

.PHONY: run test lint typecheck pytest fakes bench docs clean

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "retrocam needs Python >= 3.11")'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[$(EXTRAS)]'
	@# The corner kernel compiled ahead of time: 0.6 s of CPU less per start (needs a C compiler).
	@if command -v cc > /dev/null 2>&1; then $(BIN)/retrocam kernels build \
		|| echo "retrocam kernels build failed: numba's cached kernel is used"; \
	else echo "no C compiler: numba's cached kernel is used (retrocam kernels build)"; fi
	@touch $@

run: $(STAMP)
	@$(BIN)/retrocam run

test: lint typecheck pytest

lint: $(STAMP)
	$(BIN)/ruff check retrocam tests bench

typecheck: $(STAMP)
	$(BIN)/mypy

# Bytecode is compiled first, as an installed package has it: the suite starts retrocam in
# many subprocesses, and where PYTHONDONTWRITEBYTECODE is set each one would compile every
# module from source again (0.26 s each).
pytest: $(STAMP)
	@$(BIN)/python -m compileall -q retrocam tests bench > /dev/null
	$(BIN)/pytest

# Regenerate the recordings the fake cameras replay (see fakes/README.md): the
# simulator's rendering of the synthetic cameras' two-marker scene.
fakes: $(STAMP)
	rm -f fakes/d435.mcap fakes/kinect2.mcap
	$(BIN)/retrocam simulate --scene default --camera d435 --frames 16 --fps 15 --seed 1 --name d435 \
		--compression jpeg --ir-compression jpeg --jpeg-quality 80 -o fakes/d435.mcap
	$(BIN)/retrocam simulate --scene default --camera kinect2 --frames 10 --fps 10 --seed 2 --name kinect2 \
		--compression jpeg --jpeg-quality 80 -o fakes/kinect2.mcap

# Regenerate docs/configuration.md from the configuration schema (the tests check it is current).
docs: $(STAMP)
	$(BIN)/python -m retrocam.config_reference

bench: $(STAMP)
	$(BIN)/python -m bench.pipeline_throughput --pairs 300 --repeat 5
	$(BIN)/python -m bench.daemon_realtime --seconds 30
	$(BIN)/python -m bench.daemon_realtime --seconds 30 --warmup 5 --camera-processes
	$(BIN)/python -m bench.live_camera --camera d435 --seconds 20 --warmup 5
	$(BIN)/python -m bench.live_camera --camera kinect2 --seconds 20 --warmup 5
	$(BIN)/python -m bench.live_camera --camera d435 kinect2 --seconds 20 --warmup 5
	$(BIN)/python -m bench.live_camera --camera d435 kinect2 --seconds 20 --warmup 5 --renders 30 --back-and-forth
	$(BIN)/python -m bench.search_cost --sensor d435
	$(BIN)/python -m bench.search_cost --sensor kinect2
	$(BIN)/python -m bench.output_isolation --seconds 20
	$(BIN)/python -m bench.per_pair_cost --pairs 30 --rounds 5
	$(BIN)/python -m bench.replay_vs_naive --pairs 90 --runs 5
	$(BIN)/python -m bench.ros2_latency --seconds 20

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
