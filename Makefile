# Thin wrappers over cargo; logic lives in Rust. `make run` and `make test` are the two
# commands a fresh machine needs.
CARGO   ?= cargo
TASK    ?= reacher
DT_MS   ?= 16
ACTORS  ?= 2
STEPS   ?= 5000000
SEED    ?= 1
SCHEME  ?= dt-aware
ARGS    ?=
BIN     := target/release

.PHONY: build run test bench bench-python profile fmt check clean clean-shm hparams soak robot robot-demo experiment \
	experiment-status experiment-aggregate experiment-pack experiment-unpack slurm-up slurm-down results \
	reference-check

build:
	$(CARGO) build --release --bins

RESUME  ?=

## Train: one learner plus ACTORS actors (Ctrl-C stops every process it started).
## RESUME=runs/<id> continues that run from its newest intact checkpoint instead.
run: build
ifeq ($(RESUME),)
	$(BIN)/learner run --task $(TASK) --cycle-time-ms $(DT_MS) --actors $(ACTORS) \
		--total-physics-steps $(STEPS) --seed $(SEED) --scheme $(SCHEME) $(ARGS)
else
	$(BIN)/learner run --resume $(RESUME) $(ARGS)
endif

## Fault soak (not part of `make test`): kills and restarts actors and once the learner.
SOAK_S ?= 300
soak: build
	$(CARGO) build --release -p dtppo-tests --bins
	$(BIN)/dtppo-soak --seconds $(SOAK_S)

## Resolved b, m, γ, λ under every scheme at DT_MS.
hparams: build
	$(BIN)/learner hparams --task $(TASK) --cycle-time-ms $(DT_MS)

## Join a running UR-Reacher-2 learner (make run TASK=ur-reacher-2 DT_MS=40 ACTORS=1
## ARGS="--no-actors --actor-timeout-s 600") with the UR5 at HOST; RUN=runs/<id>
## [default: the newest run]. See docs/robot.md.
HOST    ?=
RUN     ?=
robot: build
	$(if $(HOST),,$(error HOST=<robot address> is required))
	$(BIN)/actor robot --host $(HOST) $(if $(RUN),--run-dir $(RUN)) $(ARGS)

## Rehearse the robot pipeline here: learner + ur5-emulator + robot actor (Ctrl-C stops all).
ROBOT_DT_MS ?= 40
robot-demo: build
	@id=robot-demo-$$(date +%s)-$$$$; \
	$(BIN)/ur5-emulator --host 127.0.0.1 & emu=$$!; \
	$(BIN)/learner run --task ur-reacher-2 --cycle-time-ms $(ROBOT_DT_MS) --actors 1 --no-actors \
		--run-id $$id --actor-timeout-s 600 $(ARGS) & lrn=$$!; \
	$(BIN)/actor robot --host 127.0.0.1 --run-dir runs/$$id; rc=$$?; \
	[ $$rc -eq 0 ] || kill $$lrn 2>/dev/null; wait $$lrn; kill $$emu 2>/dev/null; wait; exit $$rc

## Every test: unit tests beside the code and the cross-process tests in tests/ (the Slurm
## tests start a one-node Slurm themselves, installing slurm-wlm and munge with apt-get if missing),
## then the Python package's tests (tests/tests/python.rs: a venv in target/python-venv with
## pinned packages from PyPI, pip install ./python, pytest python/tests).
test:
	$(CARGO) test --release --workspace

## Measure every stage and end to end; writes bench/results.json, docs/benchmarks.md and the
## generated speed blocks of README.md and docs/learner-profile.md. BENCH_ARGS=--quick for a
## short pass (no 10 M-step run); BENCH_ARGS=--render-only regenerates the documents only;
## BENCH_ARGS="--stage NAME --merge" re-measures one stage into bench/results.json (the page says
## which commit, CPU and load that stage comes from).
## BASELINE=<commit or folder>: old against new instead: that build's stages and this one's run
## alternately (BENCH_ARGS="--pairs N --quick --stage NAME" narrow it), the speed ratio of every
## stage goes to bench/compare/<old>-<new>.json and docs/benchmarks.md.
BENCH_ARGS ?=
BASELINE   ?=
bench:
	$(CARGO) build --release --workspace --bins
ifeq ($(BASELINE),)
	$(BIN)/dtppo-bench $(BENCH_ARGS)
else
	$(BIN)/dtppo-bench --baseline $(BASELINE) $(BENCH_ARGS)
	$(BIN)/dtppo-bench --render-only
endif

## Flat sampling profiles (perf, cpu-clock) of the learner's update at b 16000 and 2000 and of
## the physics: bench/profiles/*.txt, read by docs/learner-profile.md.
profile: build
	scripts/profile.sh $(BIN)

## The Python package's steps/s beside Gymnasium's MuJoCo Reacher-v5 and PyBullet's Reacher
## (a venv in target/python-bench-venv); writes the table of docs/python.md and bench/python.json.
## PY_BENCH_ARGS="--seconds 1 --repeats 3" for a short pass.
PY_BENCH_ARGS ?=
bench-python:
	$(CARGO) build --release -p dtppo-tests --bin dtppo-python
	$(BIN)/dtppo-python bench $(PY_BENCH_ARGS)

# python/ is a crate of its own (not a workspace member): formatted and linted beside it
# (--target-dir: python/.cargo/config.toml is only read when cargo runs inside python/).
fmt:
	$(CARGO) fmt --all
	$(CARGO) fmt --manifest-path python/Cargo.toml

check:
	$(CARGO) fmt --all -- --check
	$(CARGO) fmt --manifest-path python/Cargo.toml -- --check
	$(CARGO) clippy --release --workspace --all-targets -- -D warnings
	$(CARGO) clippy --release --manifest-path python/Cargo.toml --target-dir target --all-targets -- -D warnings

## Reference runs (tests/src/bin/reference.rs) with the binaries of REF_BIN (default: this
## build) against the committed digests tests/reference/digests.json: a refactor keeps them,
## and a machine that matches them gives the committed numbers to the last digit.
REF_BIN ?= $(BIN)
reference-check: build
	$(BIN)/dtppo-reference record --bin-dir $(REF_BIN) --out runs/reference-digests.json
	$(BIN)/dtppo-reference compare tests/reference/digests.json runs/reference-digests.json

## Remove the iceoryx2 shared memory and files a killed run left behind.
## Run it only when no dtppo run is running.
clean-shm:
	rm -rf /dev/shm/dtppo_* /tmp/iceoryx2/dtppo_* /tmp/iceoryx2/nodes/dtppo_* /tmp/iceoryx2/services/dtppo_*

clean:
	$(CARGO) clean

## Paper-reproduction sweep: configs/experiments/$(EXP).toml at PRESET (quick or full), JOBS runs
## at a time (default: the number of cores; a run's result does not depend on it); rerunning resumes.
## Writes runs/experiments/$(EXP)-$(PRESET)/ (summary.csv, figure.png/svg).
## LAUNCHER=slurm submits the grid as one Slurm job array instead (sweep.sbatch in that folder) and
## watches it; PARTITION, ACCOUNT, QOS and SLURM_ARGS (e.g. "--max-concurrent 64 --sbatch=--constraint=x")
## pass through. See docs/experiments.md.
EXP      ?= fig1
PRESET   ?= quick
JOBS     ?= $(shell nproc 2>/dev/null || echo 1)
LAUNCHER ?= local
PARTITION ?=
ACCOUNT  ?=
QOS      ?=
SLURM_ARGS ?=
SWEEP_DIR = runs/experiments/$(EXP)-$(PRESET)
experiment: build
	$(BIN)/learner sweep --spec configs/experiments/$(EXP).toml --preset $(PRESET) --launcher $(LAUNCHER) \
		--jobs $(JOBS) $(if $(PARTITION),--partition $(PARTITION)) $(if $(ACCOUNT),--account $(ACCOUNT)) \
		$(if $(QOS),--qos $(QOS)) $(if $(filter slurm,$(LAUNCHER)),$(SLURM_ARGS)) $(ARGS)

## Done / running / pending / failed runs of that sweep folder, with an ETA.
experiment-status: build
	$(BIN)/learner sweep status $(SWEEP_DIR)

## summary.csv and the figure from whatever runs of that sweep have finished.
experiment-aggregate: build
	$(BIN)/learner sweep aggregate $(SWEEP_DIR) $(ARGS)

## Carry a sweep's finished runs across machines and sessions (runs/ is not committed):
## pack writes docs/sweeps/$(EXP)-$(PRESET).tar.xz with each finished run's done marker,
## meta.json, config.toml, metrics.csv and checkpoint.json; unpack puts them back under
## runs/experiments (never over a run folder that exists). A later build then resumes with
## ARGS=--allow-mixed-builds (runs.csv records each row's build; docs/experiments.md).
experiment-pack:
	@mkdir -p docs/sweeps
	@cd runs/experiments && ls -d $(EXP)-$(PRESET)/runs/*/done 2>/dev/null | sed 's|/done$$||' | \
		while read d; do for f in done meta.json config.toml metrics.csv checkpoint.json; do echo "$$d/$$f"; done; done | \
		sort > ../../docs/sweeps/.$(EXP)-$(PRESET).list
	tar -C runs/experiments -cJf docs/sweeps/$(EXP)-$(PRESET).tar.xz.tmp -T docs/sweeps/.$(EXP)-$(PRESET).list
	mv docs/sweeps/$(EXP)-$(PRESET).tar.xz.tmp docs/sweeps/$(EXP)-$(PRESET).tar.xz
	@echo "packed $$(grep -c '/done$$' docs/sweeps/.$(EXP)-$(PRESET).list) finished runs into docs/sweeps/$(EXP)-$(PRESET).tar.xz"; \
		rm -f docs/sweeps/.$(EXP)-$(PRESET).list
experiment-unpack:
	@mkdir -p runs/experiments
	tar -C runs/experiments --skip-old-files -xJf docs/sweeps/$(EXP)-$(PRESET).tar.xz

## A one-node Slurm cluster in runs/slurm-cluster (for trying LAUNCHER=slurm here); then
## `export SLURM_CONF=$$PWD/runs/slurm-cluster/slurm.conf`.
## It declares 3 cores (DTPPO_SLURM_CPUS) even on 2: the quick presets' tasks ask for the learner
## + 2 actors, and here, as with the local launcher, they share the machine's cores. A real
## cluster declares its real nodes; the sweep checks a task's request against them before submitting.
slurm-up:
	DTPPO_SLURM_CPUS=$$(( $$(nproc) > 3 ? $$(nproc) : 3 )) scripts/slurm-cluster.sh start runs/slurm-cluster
slurm-down:
	scripts/slurm-cluster.sh stop runs/slurm-cluster

## docs/results.md and docs/figures/claims.csv from the sweep CSVs (both presets): copies the
## finished sweeps of runs/experiments into docs/figures first.
results: build
	$(BIN)/learner report --collect runs/experiments
