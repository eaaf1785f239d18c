#!/usr/bin/env bash
# The wheel smoke test (CI runs it, `make wheel-smoke`): build needlesim's wheel, install it into
# a fresh venv OUTSIDE the source tree, and run what a new user runs:
#   1. the core install (the wheel without extras): no torch/MuJoCo/OMPL, its size on disk, the
#      time to the first gym.make, a numpy planner, the one-line "install the extra" message;
#   2. the same venv with every extra (`needlesim[all]`): phantom -> prepare -> gym.make -> plan
#      with the default (shipped SAC) policy -> render one frame -> Slicer export, then the
#      README's first-run command list verbatim in an empty folder (scripts/readme_commands.py).
#
#   bash scripts/wheel_smoke.sh [BUILD_PYTHON]
#
# BUILD_PYTHON (default .venv/bin/python) builds the wheel without build isolation (it needs
# setuptools>=77 and wheel). The fresh venv is made with $BASE_PYTHON (default python3); it gets
# the bare wheel first (step 1), then torch==$TORCH_VERSION (the CPU wheel on disk on the
# project's machines) and the wheel's extras `all`. Nothing of the source tree is on the path: PYTHONPATH and
# NEEDLESIM_SCENES are unset and the commands run in a temporary folder.
set -euo pipefail
SRC="$(cd "$(dirname "$0")/.." && pwd)"
BUILD_PYTHON="${1:-$SRC/.venv/bin/python}"
BASE_PYTHON="${BASE_PYTHON:-python3}"
TORCH_VERSION="${TORCH_VERSION:-2.13.0}"
WORK="$(mktemp -d "${TMPDIR:-/tmp}/needlesim-wheel-XXXXXX")"
trap 'rm -rf "$WORK"' EXIT
step() { echo "== wheel smoke: $* ($(( SECONDS - START )) s)"; }
# pip warns about every missing folder of this machine's local index; keep its real messages.
pip_quiet() { "$@" 2>&1 | { grep -v "is neither a file nor a directory" || true; }; }
START=$SECONDS

step "build the wheel"
had_build=0; [ -e "$SRC/build" ] && had_build=1
pip_quiet "$BUILD_PYTHON" -m pip wheel --no-deps --no-build-isolation -q -w "$WORK/dist" "$SRC"
[ "$had_build" = 1 ] || rm -rf "$SRC/build"  # setuptools' in-tree build folder
WHEEL="$(ls "$WORK"/dist/needlesim-*.whl)"
"$BUILD_PYTHON" - "$WHEEL" <<'PY'
import sys, zipfile
names = zipfile.ZipFile(sys.argv[1]).namelist()
need = ["needlesim/data/scenes/cohort.json", "needlesim/data/scenes/default/default.npz",
        "needlesim/data/scenes/template/mni152_2009a_compact.npz", "needlesim/data/models/sac/model.zip",
        "needlesim/data/models/sac/config.yaml", "needlesim/training/configs/sac.yaml"]
missing = [n for n in need if n not in names]
assert not missing, f"wheel lacks {missing}"
assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names), "wheel lacks LICENSE"
print(f"{sys.argv[1].rsplit('/', 1)[-1]}: {len(names)} files, package data present")
PY

step "core install: fresh venv ($BASE_PYTHON), the wheel without extras"
"$BASE_PYTHON" -m venv "$WORK/venv"
V="$WORK/venv/bin"
pip_quiet "$V/python" -m pip install -q "$WHEEL"

cd "$WORK"
unset PYTHONPATH NEEDLESIM_SCENES
export NEEDLESIM_DATA="$WORK/cache" MUJOCO_GL="${MUJOCO_GL:-egl}" PYOPENGL_PLATFORM="${PYOPENGL_PLATFORM:-egl}"

step "core install: no heavy library, size, time to the first gym.make, the extra's message"
"$V/python" "$SRC/scripts/wheel_smoke.py" --core
mkdir "$WORK/core" && cd "$WORK/core"
"$V/needlesim" plan --scene default --planner fastrrt -q >/dev/null
set +e
message="$("$V/needlesim" plan --scene default --planner rrt 2>&1 >/dev/null)"
code=$?
set -e
echo "needlesim plan --planner rrt (exit $code): $message"
[ "$code" = 2 ] && [ "$(printf '%s\n' "$message" | wc -l)" = 1 ] && [[ "$message" == *"needlesim[ompl]"* ]] \
  || { echo "a core install must refuse --planner rrt in one line naming the 'ompl' extra" >&2; exit 1; }
cd "$WORK"

step "every extra: torch==$TORCH_VERSION, then needlesim[all]"
pip_quiet "$V/python" -m pip install -q "torch==$TORCH_VERSION"
pip_quiet "$V/python" -m pip install -q "$WHEEL[all]"

step "needlesim phantom"
"$V/needlesim" phantom phantom --subjects 1 --tumors 1 -q
step "needlesim prepare (one subject)"
"$V/needlesim" prepare -q --t1 phantom/IXI/IXI101-Synth-0001-T1.nii.gz \
  --aseg phantom/IXI/IXI101-Synth-0001/mri/aparc.DKTatlas+aseg.deep.mgz \
  --mra phantom/IXI/IXI101-Synth-0001-MRA.nii.gz \
  --tumor phantom/BraTS/BraTS20_Training_001/BraTS20_Training_001_seg.nii.gz --out scene.npz
step "needlesim prepare --cohort (recipe, template and checksums from the package)"
"$V/needlesim" prepare -q --cohort --split train --limit 1 --verify

step "gym.make, load_policy, render one frame"
"$V/python" "$SRC/scripts/wheel_smoke.py" scene.npz

step "needlesim plan with the default policy (shipped SAC)"
set +e
"$V/needlesim" plan --scene scene.npz --planner sac --reachable-start --out plan.json
code=$?
set -e
if [ "$code" -gt 1 ] || [ ! -s plan.json ]; then echo "needlesim plan failed (exit $code)" >&2; exit 1; fi

step "needlesim export for Slicer"
"$V/needlesim" export --scene scene.npz --out slicer --plan plan.json
"$V/python" -m needlesim.training.sac --help >/dev/null
if "$V/python" -c "import training" 2>/dev/null; then echo "the wheel installs a top-level 'training'" >&2; exit 1; fi

step "the README's first-run commands, verbatim, in an empty folder"
mkdir "$WORK/readme"
PATH="$V:$PATH" "$V/python" "$SRC/scripts/readme_commands.py" --readme "$SRC/README.md" --folder "$WORK/readme"
step "passed"
