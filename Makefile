# needlesim: two commands do all the set-up on a fresh machine.
#   make demo   -> creates .venv, installs everything, runs the main job on the embedded default data
#                  (python -m training.sac: cohort -> SAC training -> held-out evaluation)
#   make test   -> creates .venv, installs everything (with dev extras), runs the test suite
#   make wheel-smoke -> builds the wheel, installs it into a fresh venv outside the tree, runs a user's session
#   make test-py OTHER_PYTHON=python3.12 -> the test suite on another Python (its own venv, .venv-<python>)
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
PIP     = $(PY) -m pip
# The CPU build of torch. On these machines the wheel lies on disk; elsewhere use
#   pip install torch==$(TORCH_VERSION) --index-url https://download.pytorch.org/whl/cpu
TORCH_VERSION ?= 2.13.0
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

OTHER_PYTHON ?= python3.12
OTHER_VENV   ?= .venv-$(notdir $(OTHER_PYTHON))

.PHONY: venv demo tour test bench clean-venv wheel-smoke test-py

$(VENV)/.installed: pyproject.toml
	bash scripts/install_system_deps.sh
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --upgrade pip
	$(PIP) install "torch==$(TORCH_VERSION)"
	$(PIP) install -e ".[all,dev]"
	touch $@

venv: $(VENV)/.installed

# The main job: build (and cache) the default synthetic cohort, train SAC (sac_fast.yaml: the paper's
# networks, faster run settings; 100k steps), evaluate it on held-out scenes beside a random policy.
demo: venv
	$(PY) -m training.sac

# A one-minute tour of the core (scene, kinematics, collision, clearance) on a toy scene.
tour: venv
	$(PY) -m needlesim.demo

test: venv
	$(PY) -m pytest -n 2 -q

# Build the wheel, install it into a fresh venv outside the source tree and run a user's session
# there (phantom -> prepare -> gym.make -> plan with the shipped policy -> render -> export).
wheel-smoke: venv
	bash scripts/wheel_smoke.sh $(PY)

# The test suite on another Python (e.g. python3.12): its own venv, the same extras. The CPU wheel
# of torch on disk is for Python 3.11 only, so on another Python pip takes PyPI's torch==2.13.0,
# a CUDA build (about 3.5 GB with its nvidia-* packages; it runs on the CPU all the same).
$(OTHER_VENV)/.installed: pyproject.toml
	$(OTHER_PYTHON) -m venv $(OTHER_VENV)
	$(OTHER_VENV)/bin/python -m pip install --upgrade pip
	$(OTHER_VENV)/bin/python -m pip install "torch==$(TORCH_VERSION)"
	$(OTHER_VENV)/bin/python -m pip install -e ".[all,dev]"
	# The CUDA build brings triton (GPU kernels for torch.compile), whose import segfaults here
	# without a GPU (seen in SB3's Adam set-up on Python 3.12); torch runs without it.
	$(OTHER_VENV)/bin/python -m pip uninstall -y triton
	touch $@

test-py: $(OTHER_VENV)/.installed
	$(OTHER_VENV)/bin/python -m pytest -n 2 -q

bench: venv
	for f in benchmarks/bench_*.py; do $(PY) $$f || exit 1; done

clean-venv:
	rm -rf $(VENV)
