#!/usr/bin/env bash
# The wheels an offline accelerator host needs beside what it has (JAX with its CUDA plugin,
# Flax, Optax, Orbax, chex, NumPy, matplotlib, imageio, pillow, rich, filelock, pytest):
# Gymnasium, MO-Gymnasium and modqn's other pure-Python dependencies, downloaded here, on a
# machine with network, for the host's Python. scripts/paper-on-gpu.sh installs them from the
# folder without the network.
#
#   scripts/accelerator-wheels.sh [DIR] [PYTHON_VERSION]     (default: wheels 3.12)
set -euo pipefail
dir=${1:-wheels}
python_version=${2:-3.12}
mkdir -p "$dir"
# Pure Python, any platform.
pure=(gymnasium farama-notifications mo-gymnasium tyro docstring-parser typeguard)
# Binary: MO-Gymnasium imports pygame when it is imported.
binary=(pygame-ce)
version_of() {  # the version installed here, so that the accelerator trains what was tested
  python3 -m pip show "$1" 2>/dev/null | sed -n 's/^Version: //p'
}
for name in "${pure[@]}" "${binary[@]}"; do
  version=$(version_of "$name")
  spec=$name${version:+==$version}
  python3 -m pip download -q --no-deps --only-binary=:all: --python-version "$python_version" \
    --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 \
    --platform manylinux2014_x86_64 --platform any -d "$dir" "$spec"
done
ls -la "$dir"
du -sh "$dir"
