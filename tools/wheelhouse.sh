#!/usr/bin/env bash
# A wheelhouse for a GPU node that cannot reach a package index (an offline cluster node, a lent machine): every
# wheel jerl needs there, from pyproject.toml's own dependencies (and the minatar extra), for that node's Python,
# downloaded here. CUDA=12 adds jax's CUDA 12 plugin (a node whose Python lacks it); a node whose environment
# already has a GPU jax can skip the jax wheels when it installs (pip keeps a satisfied requirement).
#   tools/wheelhouse.sh [DIR] [PYTHON_VERSION] [EXTRA_REQUIREMENT...]
#   (default: .whl, this Python's version; e.g. `CUDA=12 tools/wheelhouse.sh .whl 3.12 rejax==0.1.3`)
# On the node: pip install --no-index --find-links DIR jerl (or --no-deps DIR/*.whl --target SITE, as below).
set -euo pipefail
top=$(git rev-parse --show-toplevel)
cd "$top"
dir=${1:-.whl}; py=${2:-$(python3 -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')}
shift $(( $# < 2 ? $# : 2 ))
mkdir -p "$dir"
# The requirements as pyproject.toml states them: the dependencies and the minatar extra.
mapfile -t reqs < <(python3 - <<'PY'
import os, tomllib
p = tomllib.load(open("pyproject.toml", "rb"))["project"]
for r in p["dependencies"] + p["optional-dependencies"]["minatar"]:
    if os.environ.get("CUDA") and r.startswith("jax>"):
        r = r.replace("jax", f"jax[cuda{os.environ['CUDA']}]", 1)
    print(r)
PY
)
python3 -m pip download -q --dest "$dir" --only-binary=:all: --python-version "$py" --implementation cp \
  --platform manylinux2014_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux_2_27_x86_64 \
  --platform manylinux_2_28_x86_64 \
  --platform any "${reqs[@]}" "$@"
python3 -m pip wheel -q --no-deps -w "$dir" .          # jerl itself
ls "$dir" | wc -l | xargs echo "wheels in $dir:"
echo "on the node: python3 -m pip install --no-index --find-links $dir jerl"
