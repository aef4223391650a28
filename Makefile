# `make test` and `make train` install from requirements/lock.txt (every package pinned, transitive ones
# included), so every machine gets the tested set; setup.cfg keeps ranges for library users.
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
TORCH := torch==2.13.0
LOCK := requirements/lock.txt
LINTED := sb3_d4td3 tests benchmarks sb3_d4td3_hook.py setup.py
PYTEST := OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) -m pytest
# the suite on every core, one torch thread each; a file's tests stay together in one worker (their module fixtures
# are made once)
PARALLEL := -n auto --dist loadfile
# the oldest MuJoCo that setup.cfg allows, installed beside the locked one for `test-mujoco-oldest`
MUJOCO_OLDEST := $(shell sed -n 's/^ *mujoco>=\([0-9.]*\),.*/\1/p' setup.cfg)
LATEST_VENV := .venv-latest
LOCK_VENV := .venv-lock
# the original environment (osim-rl 3.0.11's L2M2019Env on OpenSim 4.6), for benchmarks only: never a dependency
ORIGINAL_VENV := .venv-original
OSIM_RL := osim-rl-3.0.11

.PHONY: install train test test-fast test-isa original docs test-sb3 test-mujoco-oldest test-latest lint lock clean

# A new lock (or new metadata) rebuilds the environment from nothing: no package survives from an older set.
$(VENV)/.installed: $(LOCK) setup.cfg setup.py pyproject.toml
	rm -rf $(VENV)
	python3 -m venv $(VENV)
	$(PIP) install --no-deps $$(grep -E '^(pip|setuptools|wheel)==' $(LOCK))
	$(PIP) install $(TORCH)
	$(PIP) install --no-deps -r $(LOCK)
	$(PIP) install --no-deps --no-build-isolation -e .
	$(PIP) check
	touch $@

# The C kernels (built in place by the editable install) again whenever a source changes.
KERNELS := $(wildcard sb3_d4td3/*/csrc/*.[ch] sb3_d4td3/*/*/csrc/*.[ch])
$(VENV)/.kernels: $(VENV)/.installed $(KERNELS)
	$(PIP) install --no-deps --no-build-isolation -e .
	touch $@

install: $(VENV)/.installed $(VENV)/.kernels

train: install
	$(PY) -m sb3_d4td3.train

lint: install
	$(VENV)/bin/ruff check $(LINTED)
	$(VENV)/bin/ruff format --check $(LINTED)
	$(VENV)/bin/mypy sb3_d4td3

test: install lint test-isa test-mujoco-oldest test-sb3 docs
	SB3_D4TD3_LOCK=$(LOCK) $(PYTEST) $(PARALLEL) --durations=20 tests  # the slowest tests named: where CI time goes

# The Sphinx site, warnings as errors (-E: every page re-read, so no warning hides behind an incremental build).
docs: install
	$(PY) -m sphinx -E -W --keep-going -q -b html docs docs/_build/html

# While working: everything but the tests marked slow, no lint.
test-fast: install
	$(PYTEST) $(PARALLEL) -m "not slow" tests

# The precision tests on every CPU path of bfloat16 matmuls this machine reaches (AMX, AVX512-BF16, emulated), each
# under a cap of oneDNN's instruction set; the summary names the paths it could not reach here.
test-isa: install
	OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) tests/isa_paths.py

# SB3's own TD3 tests, from the installed SB3 version's sdist, with TD3 replaced by D4TD3.
test-sb3: install
	OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) tests/sb3_compat/run_sb3_td3_tests.py

# The env's tests on the oldest MuJoCo that setup.cfg allows (the locked, newest one is tested by `test`); the osim
# kernel's among them: one build calls into either libmujoco.
$(VENV)/mujoco-oldest/.installed: $(VENV)/.installed
	rm -rf $(VENV)/mujoco-oldest
	$(PIP) install --no-deps --target $(VENV)/mujoco-oldest mujoco==$(MUJOCO_OLDEST)
	touch $@

test-mujoco-oldest: $(VENV)/mujoco-oldest/.installed
	PYTHONPATH=$(VENV)/mujoco-oldest SB3_D4TD3_EXPECT_MUJOCO=$(MUJOCO_OLDEST) $(PYTEST) -q \
		tests/test_install.py tests/test_model.py tests/test_l2m_env.py tests/test_l2m_reward.py tests/test_l2m_osim_kernel.py

# The newest releases that setup.cfg's ranges allow (torch stays the CPU build), in a separate environment,
# on the smoke subset: drift shows up here before a user reports it.
test-latest:
	rm -rf $(LATEST_VENV)
	python3 -m venv $(LATEST_VENV)
	$(LATEST_VENV)/bin/python -m pip install --upgrade pip setuptools wheel
	$(LATEST_VENV)/bin/python -m pip install $(TORCH)
	echo "$(TORCH)" > $(LATEST_VENV)/torch-constraint.txt  # an eager upgrade would pull a multi-GB CUDA build
	$(LATEST_VENV)/bin/python -m pip install --upgrade --upgrade-strategy eager -c $(LATEST_VENV)/torch-constraint.txt \
		-e ".[test]"
	$(LATEST_VENV)/bin/python -m pip list --format=freeze | grep -i -E '^(mujoco|gymnasium|stable.baselines3|sb3.contrib|rl.zoo3|numpy|ray)=='
	OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(LATEST_VENV)/bin/python -m pytest -m smoke tests

# Re-resolve the lock from setup.cfg's ranges (the newest releases they allow), with torch's CPU build.
lock:
	rm -rf $(LOCK_VENV)
	python3 -m venv $(LOCK_VENV)
	$(LOCK_VENV)/bin/python -m pip install pip-tools==7.7.0
	$(LOCK_VENV)/bin/pip-compile --upgrade --extra test --allow-unsafe --strip-extras --no-emit-index-url \
		--no-emit-find-links -c requirements/torch-cpu.txt -o $(LOCK) setup.cfg requirements/tools.in
	sed -i 's/^torch==2\.13\.0+cpu$$/torch==2.13.0/' $(LOCK)
	rm -rf $(LOCK_VENV)

# The original env beside ours, for `benchmarks/env_speed.py` only: OpenSim 4.6 from PyPI in its own environment,
# osim-rl from its sdist with its two known patches (prescribeControlForActuator takes the muscle's name on OpenSim
# 4.6; its reflex controller compares strings with `is`).
$(ORIGINAL_VENV)/.installed:
	rm -rf $(ORIGINAL_VENV)
	python3 -m venv $(ORIGINAL_VENV)
	$(ORIGINAL_VENV)/bin/python -m pip install opensim==4.6 "scipy<1.14" gym
	mkdir -p $(ORIGINAL_VENV)/src
	$(ORIGINAL_VENV)/bin/python -m pip download --no-deps --no-binary :all: -d $(ORIGINAL_VENV)/src osim-rl==3.0.11
	tar xzf $(ORIGINAL_VENV)/src/$(OSIM_RL).tar.gz -C $(ORIGINAL_VENV)/src
	sed -i 's/prescribeControlForActuator(j, func)/prescribeControlForActuator(self.muscleSet.get(j).getName(), func)/' \
		$(ORIGINAL_VENV)/src/$(OSIM_RL)/osim/env/osim.py
	sed -i "s/mode is '\([23]D\)'/mode == '\1'/" $(ORIGINAL_VENV)/src/$(OSIM_RL)/osim/control/osim_loco_reflex_song2019.py
	grep -q 'getName(), func)' $(ORIGINAL_VENV)/src/$(OSIM_RL)/osim/env/osim.py  # the patches took
	! grep -q "mode is '" $(ORIGINAL_VENV)/src/$(OSIM_RL)/osim/control/osim_loco_reflex_song2019.py
	$(ORIGINAL_VENV)/bin/python -m pip install --no-deps $(ORIGINAL_VENV)/src/$(OSIM_RL)
	$(ORIGINAL_VENV)/bin/python -c "from osim.env import L2M2019Env; L2M2019Env(visualize=False).reset()"
	touch $@

original: $(ORIGINAL_VENV)/.installed

clean:
	rm -rf $(VENV) $(LATEST_VENV) $(LOCK_VENV) build *.egg-info docs/_build
