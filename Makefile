# recede: the two commands of the quick start are `make demo` and `make test`.
# Both set up what they need (the Python venv with the pinned packages, the cargo build)
# and are safe to re-run.

PYTHON ?= python3
VENV   := .venv
STAMP  := $(VENV)/.requirements-installed
CARGO  := cargo
export VIRTUAL_ENV := $(abspath $(VENV))
# A build from scratch (CI) gains nothing from incremental artifacts.
ifeq ($(CI),true)
export CARGO_INCREMENTAL := 0
endif

.PHONY: demo test venv build lesson test-core bench package lint clean python test-python crocoddyl-venv chromium

# Crocoddyl, the DDP peer of `make bench`, in a venv of its own: it needs another `pin`.
PEER_VENV  := .venv-crocoddyl
PEER_STAMP := $(PEER_VENV)/.requirements-installed

$(STAMP): python/requirements.txt
	@$(PYTHON) -c 'import sys; assert sys.version_info[:2] == (3, 11), "recede needs CPython 3.11 (found " + sys.version.split()[0] + ")"'
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --disable-pip-version-check --quiet -r python/requirements.txt
	@touch $@

venv: $(STAMP)

$(PEER_STAMP): python/requirements-crocoddyl.txt
	$(PYTHON) -m venv $(PEER_VENV)
	$(PEER_VENV)/bin/pip install --disable-pip-version-check --quiet -r python/requirements-crocoddyl.txt
	@touch $@

crocoddyl-venv: $(PEER_STAMP)

build: venv
	$(CARGO) build --locked --workspace --all-targets

demo: venv
	$(CARGO) run --locked --quiet -- track --robot panda --out runs/panda --html
	@echo "open runs/panda/replay.html (the run in 3D) and the plots runs/panda/*.png (log: track.csv, figures: summary.json, settings: scenario.toml)"

lesson: venv
	$(CARGO) run --locked --quiet -- lesson --plot runs/lesson/lesson.png

test: venv crocoddyl-venv chromium
	$(CARGO) test --locked --workspace --no-fail-fast
	$(CARGO) run --locked --quiet --example own_plant
	$(CARGO) run --locked --quiet --example own_plant -- offset-free
	$(CARGO) run --locked --quiet --example online_reference
	$(MAKE) --no-print-directory test-python
	$(MAKE) --no-print-directory package
	$(MAKE) --no-print-directory lint

# Headless Chromium for the test of the 3D replay: Debian's package where it is missing (as
# root, or through sudo); where it cannot be installed that test says so and is skipped.
chromium:
	@command -v chromium >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ]; then SUDO=; elif command -v sudo >/dev/null 2>&1; then SUDO="sudo -n"; else SUDO=none; fi; \
	  if [ "$$SUDO" != none ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing Debian's chromium for the replay test"; \
	    $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq chromium >/dev/null \
	      || echo "note: chromium could not be installed: the replay test will be skipped"; \
	  else echo "note: no apt-get or root to install chromium: the replay test will be skipped"; fi; }

# The Python package `recede` into the venv, built like `pip install ./python` does but in
# the optimized dev profile the tests share (users get the release build).
python: venv
	PATH="$(abspath $(VENV))/bin:$$PATH" MATURIN_PEP517_ARGS="--profile dev" $(VENV)/bin/pip install --disable-pip-version-check --quiet --no-build-isolation --no-deps --force-reinstall ./python

# pytest against the CLI of the same checkout, then the Python examples, shortened.
test-python: python
	$(CARGO) build --locked --quiet --bin recede
	RECEDE_BIN=$(abspath target/debug/recede) $(VENV)/bin/python -m pytest -q python/tests
	$(VENV)/bin/python python/examples/mujoco_panda.py --duration 1.5 --no-plot
	$(VENV)/bin/python python/examples/mujoco_panda.py --robot kinova --duration 1.5 --no-plot
	$(VENV)/bin/python python/examples/mujoco_panda.py --duration 1.5 --no-plot --mass-scale 1.2 --damping 0.5 --frictionloss 0.2 --offset-free --error-bound 2e-3
	$(VENV)/bin/python python/examples/mujoco_panda.py --duration 1.5 --no-plot --model-armature 0.1 --mass-scale 1.2 --damping 0.5 --frictionloss 0.2 --offset-free --error-bound 3e-4
	$(VENV)/bin/python python/examples/mujoco_panda.py --duration 1.5 --no-plot --model-armature 0.1 --mass-scale 1.2 --model-damping 0.5 --model-frictionloss 0.2 --offset-free --error-bound 1.5e-4
	$(VENV)/bin/python python/examples/mujoco_panda.py --duration 1.5 --no-plot --model-delay --mass-scale 1.2 --offset-free --error-bound 4e-4
	$(VENV)/bin/python python/examples/mujoco_panda.py --duration 1.5 --no-plot --armature 0.1 --damping 1 --offset-free --error-bound 5e-4
	$(VENV)/bin/python python/examples/own_reference.py --duration 3

# Formatting, clippy on every target and the docs, all without warnings.
lint:
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --locked --workspace --all-targets --quiet -- -D warnings
	RUSTDOCFLAGS="-D warnings" $(CARGO) doc --locked --workspace --no-deps --quiet

# Every crate packs on its own (no file from outside it; license, readme, metadata).
package:
	$(CARGO) package --locked --offline --allow-dirty --no-verify --quiet -p recede-linalg -p recede-zoh -p recede-mpc -p recede-robot -p recede-track -p recede-pinocchio -p recede

# The Python-free crates alone (the tracker on the native models included), with no venv.
test-core:
	env -u VIRTUAL_ENV $(CARGO) test --locked -p recede-linalg -p recede-zoh -p recede-mpc -p recede-robot -p recede-track

bench: venv crocoddyl-venv
	rm -f docs/benchmarks.md.new
	$(CARGO) run --locked --release -- bench --robot panda --ts 0.001 --horizon 10,20,50,100 --solver riccati,condensed --prefetch both --peer --record docs/benchmarks.md.new
	$(CARGO) run --locked --release -- bench --robot panda --constraints urdf --qp-solver ipm --horizon 20,100 --ts 0.001 --crocoddyl $(PEER_VENV)/bin/python --record docs/benchmarks.md.new
	$(CARGO) run --locked --release -- bench --robot panda --constraints urdf --horizon 20 --ts 0.001 --offset 0.3 --runs 5 --crocoddyl $(PEER_VENV)/bin/python --record docs/benchmarks.md.new
	$(CARGO) run --locked --release -- bench --robot panda --ts 0.001 --horizon 20 --solver riccati --crocoddyl $(PEER_VENV)/bin/python --record docs/benchmarks.md.new
	$(CARGO) run --locked --release -- bench --robot panda --ts 0.001 --horizon 20 --solver riccati --linearize rti --prefetch both --crocoddyl $(PEER_VENV)/bin/python --record docs/benchmarks.md.new
	$(CARGO) run --locked --release -- bench --robot panda --ts 0.001 --horizon 20 --constraints urdf --qp-solver ipm --linearize rti --prefetch both --record docs/benchmarks.md.new
	$(CARGO) run --locked --release -- bench --robot panda --constraints urdf --horizon 10,20,50 --ts 0.005 --duration 1 --record docs/benchmarks.md.new
	$(CARGO) run --locked --release -- bench --robot panda --ts 0.001 --horizon 20 --solver riccati,condensed --offset-free both --record docs/benchmarks.md.new
	$(CARGO) run --locked --release -- sweep examples/payload_sweep.toml --workers 1,2 --out target/payload-sweep --record docs/benchmarks.md.new
	$(CARGO) bench --locked -p recede-linalg --bench kernels -- --warm-up-time 1 --measurement-time 3
	$(CARGO) bench --locked -p recede-linalg --bench paired
	$(CARGO) bench --locked -p recede-track --bench estimator -- --warm-up-time 1 --measurement-time 3
	$(VENV)/bin/python python/kernel_record.py target/criterion target/paired-kernels.tsv docs/benchmarks.md.new
	PATH="$(abspath $(VENV))/bin:$$PATH" $(VENV)/bin/pip install --disable-pip-version-check --quiet --no-build-isolation --no-deps --force-reinstall ./python
	$(VENV)/bin/python python/benchmarks/step_overhead.py --steps 3000 --record docs/benchmarks.md.new
	$(VENV)/bin/python python/benchmarks/step_overhead.py --steps 3000 --solver riccati --record docs/benchmarks.md.new
	mv docs/benchmarks.md.new docs/benchmarks.md

clean:
	rm -rf target $(VENV) $(PEER_VENV) runs
