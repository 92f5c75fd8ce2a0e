#!/usr/bin/env bash
# Build the dogbo wheel (failing on any setuptools warning) and check it works on its own: fresh
# venv in a temp dir, torch 2.13.0 (the CPU build on this machine's disk) first, then the wheel
# with the core dependencies only -- the kernels import and fit a GP without MuJoCo -- then with
# the `all` extra, and -- from a directory where the source tree is not importable -- compile the
# hardware model, take one MuJoCo step and run a 50 ms nominal 5-D rollout.
#
# Usage: bash scripts/check_wheel.sh       (PYTHON=python3.11 to pick the interpreter)
# Env:   KEEP_TMP=1 keeps the temp dir for inspection.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PYTHON="${PYTHON:-python3}"
TORCH_SPEC="${TORCH_SPEC:-torch==2.13.0}"

TMP="$(mktemp -d "${TMPDIR:-/tmp}/dogbo-wheelcheck.XXXXXX")"
cleanup() { if [[ "${KEEP_TMP:-0}" == 1 ]]; then echo "kept $TMP"; else rm -rf "$TMP"; fi; }
trap cleanup EXIT

step() { echo "==> $*"; }

step "fresh venv in $TMP/venv"
"$PYTHON" -m venv "$TMP/venv"
VPY="$TMP/venv/bin/python"
"$VPY" -m pip install --quiet --upgrade pip

# Build from a clean copy of the work tree (tracked and untracked, minus ignored files), so a
# stale build/ directory cannot leak into the wheel and the repo gets no build/ or egg-info.
step "copy sources to $TMP/src"
mkdir -p "$TMP/src"
"$VPY" - "$REPO" "$TMP/src" <<'EOF'
import os, shutil, subprocess, sys

repo, dst = sys.argv[1:]
try:
    out = subprocess.run(["git", "-C", repo, "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                         check=True, capture_output=True).stdout.decode()
    files = [f for f in out.split("\0") if f and os.path.isfile(os.path.join(repo, f))]
except (OSError, subprocess.CalledProcessError):
    files = None  # not a git checkout: copy everything but the usual clutter
if files is None:
    shutil.copytree(repo, dst, dirs_exist_ok=True,
                    ignore=shutil.ignore_patterns(".git", ".venv", "build", "dist", "*.egg-info",
                                                  "__pycache__", "outputs", "multirun"))
else:
    for f in files:
        os.makedirs(os.path.join(dst, os.path.dirname(f)), exist_ok=True)
        shutil.copy2(os.path.join(repo, f), os.path.join(dst, f))
print(f"copied {len(files) if files is not None else 'all'} files")
EOF

step "build wheel"
"$VPY" -m pip wheel --no-deps -v "$TMP/src" -w "$TMP/whl" > "$TMP/build.log" 2>&1 \
    || { tail -40 "$TMP/build.log" >&2; exit 1; }
# setuptools' own warnings (a package missing from the configuration, a deprecated option);
# "byte-compiling is disabled" only says that pip builds with PYTHONDONTWRITEBYTECODE
if grep -E "Warning|warning:" "$TMP/build.log" | grep -v "byte-compiling is disabled"; then
    echo "the wheel build printed the warnings above" >&2; exit 1
fi
WHEELS=("$TMP"/whl/dogbo-*.whl)
[[ ${#WHEELS[@]} -eq 1 && -f "${WHEELS[0]}" ]] || { echo "expected exactly one dogbo wheel, got: ${WHEELS[*]}" >&2; exit 1; }
WHEEL="${WHEELS[0]}"
echo "built $(basename "$WHEEL")"

step "check wheel contents"
"$VPY" - "$WHEEL" "$TMP/src" <<'EOF'
import pathlib, sys, zipfile

wheel, src = sys.argv[1], pathlib.Path(sys.argv[2])
names = set(zipfile.ZipFile(wheel).namelist())
missing = [n for n in ("dogbo/assets/__init__.py", "dogbo/assets/atrias.xml") if n not in names]
# Every Python file of the source package must ship: pyproject lists packages by hand
# (dogbo.assets lives outside dogbo/, which setuptools' find cannot map), so a new
# subpackage that is not added to [tool.setuptools].packages would silently go missing.
for py in sorted((src / "dogbo").rglob("*.py")):
    rel = py.relative_to(src).as_posix()
    if "__pycache__" not in rel and rel not in names:
        missing.append(rel)
# the data packages: assets/ -> dogbo/assets/, conf/ -> dogbo/conf/
for top, pkg, suffixes in (("assets", "dogbo/assets", {".xml", ".npz", ".parquet", ".json", ".py"}),
                           ("conf", "dogbo/conf", {".yaml", ".py"})):
    for f in sorted((src / top).rglob("*")):
        rel = f"{pkg}/{f.relative_to(src / top).as_posix()}"
        if f.is_file() and f.suffix in suffixes and "__pycache__" not in rel and rel not in names:
            missing.append(rel)
if missing:
    sys.exit("wheel is missing (add the package to [tool.setuptools].packages in pyproject.toml):\n  "
             + "\n  ".join(missing))
print(f"{len(names)} files, dogbo/assets/atrias.xml present")
EOF

step "install $TORCH_SPEC, then the wheel with its core dependencies only"
"$VPY" -m pip install --quiet "$TORCH_SPEC"
"$VPY" -m pip install --quiet "$WHEEL"

step "the kernels without the simulator"
mkdir -p "$TMP/run"
cd "$TMP/run"
env -u PYTHONPATH "$VPY" - <<'EOF'
import importlib.util

import torch
from botorch.fit import fit_gpytorch_mll
from botorch.models import SingleTaskGP
from gpytorch.mlls import ExactMarginalLogLikelihood

from dogbo import DoGKernel, FeatureTable

for absent in ("mujoco", "hydra", "pandas"):
    assert importlib.util.find_spec(absent) is None, f"the core install pulled in {absent}"
grid = torch.rand(200, 3, dtype=torch.float64)
table = FeatureTable(grid, torch.sin(3 * grid).sum(-1, keepdim=True))
X = grid[:12]
y = (table(X) - 1.0).square()
gp = SingleTaskGP(X, y, covar_module=DoGKernel(table))
fit_gpytorch_mll(ExactMarginalLogLikelihood(gp.likelihood, gp))
mean = gp.posterior(grid[12:20]).mean
assert mean.shape == (8, 1) and torch.isfinite(mean).all()
print("core install: DoGKernel fits a SingleTaskGP without mujoco, hydra or pandas")
EOF
# the apps and the simulator name the extra they need
if "$TMP/venv/bin/dogbo-run" --help > "$TMP/noextra.log" 2>&1; then
    echo "dogbo-run ran without its extra" >&2; exit 1
fi
grep -q "pip install 'dogbo\[all\]'" "$TMP/noextra.log" \
    || { cat "$TMP/noextra.log" >&2; echo "dogbo-run without the all extra does not name it" >&2; exit 1; }
sim_out="$(env -u PYTHONPATH "$VPY" -c "import dogbo.sim" 2>&1 || true)"
grep -q "pip install 'dogbo\[sim\]'" <<< "$sim_out" \
    || { echo "$sim_out" >&2; echo "import dogbo.sim without the sim extra does not name it" >&2; exit 1; }
echo "without extras: dogbo-run and dogbo.sim name the extra to install"

step "install the wheel with the all extra"
"$VPY" -m pip install --quiet "$WHEEL[all]"

step "import and simulate from outside the source tree"
cd "$TMP/run"
env -u PYTHONPATH "$VPY" - "$TMP/venv" <<'EOF'
import pathlib, sys
from importlib import resources

import mujoco
import numpy as np

import dogbo
import dogbo.sim.rollout as rollout
from dogbo.sim import robot as robot_mod
from dogbo.sim.controllers import registry

venv = pathlib.Path(sys.argv[1]).resolve()
pkg = pathlib.Path(dogbo.__file__).resolve()
assert venv in pkg.parents, f"dogbo imported from {pkg}, not from the venv {venv}"
asset = robot_mod.asset_path().resolve()
assert asset.parent == pkg.parent / "assets", f"asset found at {asset}, not inside the installed package"
print(f"dogbo from {pkg.parent}; asset {asset}")
conf = pathlib.Path(str(resources.files("dogbo.conf"))).resolve()
assert conf == pkg.parent / "conf" and any(conf.glob("*.yaml")), f"no Hydra configs in {conf}"

robot = rollout.get_robot("hardware")
data = mujoco.MjData(robot.model)
mujoco.mj_step(robot.model, data)
assert data.time > 0 and np.isfinite(data.qpos).all(), "one mj_step on the hardware model failed"
print(f"hardware model: nq={robot.model.nq} nu={robot.model.nu}; one step ok (t={data.time:g} s)")

params = registry.space("5d").nominal_free()[None]
out = rollout.simulate("hardware", "5d", params, duration_s=0.05)
status = str(out.outcome.status[0])
print(f"simulate(hardware, 5d, nominal, 0.05 s): status={status} "
      f"fall_reason={str(out.fall_reason[0])!r} sim_steps={out.sim_steps}")
assert status in ("walked", "fell", "diverged"), f"unexpected status {status!r}"
assert out.sim_steps > 0, "the rollout took no MuJoCo steps"

# controllers are found in the installed package (the VNMC is a subpackage)
assert set(registry.CONTROLLERS) >= {"5d", "9d", "50d"}, f"controllers found: {sorted(registry.CONTROLLERS)}"
from dogbo.maps import features as feature_maps
shipped = feature_maps.shipped_map("5d", "hardware")  # its key must hold with the installed sources
print(f"controllers {', '.join(registry.CONTROLLERS)}; shipped 5d hardware map valid (key {shipped.meta['key']})")
EOF

step "the figures' sweeps from the installed package (the grids sweeper, the experiment configs)"
jobs=$(env -u PYTHONPATH "$(dirname "$VPY")/dogbo-run" -m +experiment=figure2 hydra.sweeper.dry_run=true | grep -c '^#')
[ "$jobs" = 48 ] || { echo "dogbo-run -m +experiment=figure2 lists $jobs jobs, not 48"; exit 1; }
echo "+experiment=figure2: $jobs settings"

step "wheel check passed"
