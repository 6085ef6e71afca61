#!/usr/bin/env bash
# The paper's protocol on the local accelerator, as one program, without the network:
# `modqn reproduce --preset paper --seeds 6` (both variants and every seed in one batch over the
# local devices), after a check that this JAX computes the right numbers. Writes into OUT:
#   environment.txt   Python, JAX and its devices
#   check.log         the jit-against-no-jit checks (tests marked production_flags)
#   reproduce/        the reproduction: tables.md, comparison.md, results.json, figures, runs
#   reproduce.log     its output
#   timing.json       wall seconds of each phase, and the training's compile and steps/s
#
#   scripts/paper-on-gpu.sh OUT [--budget STEPS] [--seeds N] [--preset paper|quick|smoke]
#                               [--episodes N] [--wheels DIR] [--no-check]
#
# --budget: environment steps per run (a multiple of the preset's chunk, 10,000 for the paper
# preset), so that a first try fits a few minutes; the same OUT later resumes to a larger
# budget or the whole protocol. The settings are checked as `modqn reproduce` checks them
# before anything runs. Packages the host lacks (Gymnasium, MO-Gymnasium, tyro...)
# are installed from --wheels (made by scripts/accelerator-wheels.sh on a machine with
# network) into a temporary folder; nothing is fetched.
set -euo pipefail
usage() { awk 'NR > 1 && !/^#/ { exit } NR > 1 { sub(/^# ?/, ""); print }' "$0" >&2; exit 2; }
[[ $# -ge 1 && $1 != -* ]] || usage
out=$1
shift
budget="" seeds=6 preset=paper episodes="" wheels="" check=1
while [[ $# -gt 0 ]]; do
  case $1 in
    --budget) budget=${2:?--budget needs a number of steps}; shift 2 ;;
    --seeds) seeds=${2:?--seeds needs a number}; shift 2 ;;
    --preset) preset=${2:?--preset needs paper, quick or smoke}; shift 2 ;;
    --episodes) episodes=${2:?--episodes needs a number}; shift 2 ;;
    --wheels) wheels=${2:?--wheels needs a folder}; shift 2 ;;
    --no-check) check=0; shift ;;
    *) echo "paper-on-gpu.sh: unknown argument $1" >&2; usage ;;
  esac
done
whole() { [[ $2 =~ ^[1-9][0-9]*$ ]] || { echo "paper-on-gpu.sh: $1 needs a positive whole number, got $2" >&2; exit 2; }; }
[[ -z $budget ]] || whole --budget "$budget"
whole --seeds "$seeds"
[[ -z $episodes ]] || whole --episodes "$episodes"
repo=$(cd "$(dirname "$0")/.." && pwd)
python=${PYTHON:-python3}
modules=(jax flax optax orbax.checkpoint chex numpy matplotlib imageio PIL rich filelock
  gymnasium mo_gymnasium tyro)
missing() {
  "$python" - "${modules[@]}" <<'PY'
import importlib, sys
absent = []
for name in sys.argv[1:]:
    try:
        importlib.import_module(name)
    except Exception:  # an import that fails for any reason is missing here
        absent.append(name)
print(" ".join(absent))
PY
}
absent=$(missing)
if [[ -n $absent && -n $wheels ]]; then
  [[ -d $wheels ]] || { echo "paper-on-gpu.sh: --wheels $wheels is not a folder" >&2; exit 3; }
  site=$(mktemp -d)
  "$python" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target "$site" \
    "$wheels"/*.whl
  export PYTHONPATH=$site${PYTHONPATH:+:$PYTHONPATH}
  absent=$(missing)
fi
if [[ -n $absent ]]; then
  version=$("$python" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')
  echo "paper-on-gpu.sh: missing Python packages: $absent" >&2
  echo "  make their wheels on a machine with network: scripts/accelerator-wheels.sh DIR $version" >&2
  echo "  then pass --wheels DIR (a package there that is not a wheel for Python $version fails)" >&2
  exit 3
fi
export PYTHONPATH=$repo/src${PYTHONPATH:+:$PYTHONPATH}
args=(--preset "$preset" --seeds "$seeds" --out "$out/reproduce" --no-progress)
[[ -n $budget ]] && args+=(--steps "$budget")
[[ -n $episodes ]] && args+=(--episodes "$episodes")
# The reproduction's own checks of these settings (a budget that is not a multiple of the
# preset's chunk, a folder holding something else), before anything runs.
"$python" - "${args[@]}" <<'PY' || exit 2
import sys

import tyro

from modqn.apps.reproduce import reproduction_config
from modqn.cli import ReproduceArgs
from modqn.config import ConfigError

a = tyro.cli(ReproduceArgs, args=sys.argv[1:], prog="paper-on-gpu.sh")
try:
    reproduction_config(a.preset, a.seeds, a.out, a.episodes, a.decision_value_losses, a.steps)
except ConfigError as error:
    flags = {"train.total_steps": "--budget", "seeds": "--seeds", "episodes": "--episodes"}
    flag = flags.get(str(error).split(":")[0], "")
    print(f"paper-on-gpu.sh: {flag + ': ' if flag else ''}{error}", file=sys.stderr)
    sys.exit(2)
PY
mkdir -p "$out"
out=$(cd "$out" && pwd)
cd "$repo"
"$python" - <<'PY' | tee "$out/environment.txt"
import sys
import jax
print(f"python {sys.version.split()[0]}, jax {jax.__version__}, backend {jax.default_backend()}")
for d in jax.local_devices():
    print(f"device {d.id}: {d.device_kind}")
PY
now() { date +%s.%N; }
check_times=""
if [[ $check == 1 ]]; then
  started=$(now)
  if ! "$python" -m pytest -n 0 -p no:cacheprovider -m production_flags \
      tests/agent/test_learner.py tests/envs/cleaner/test_cleaner.py >"$out/check.log" 2>&1; then
    tail -n 30 "$out/check.log" >&2
    echo "paper-on-gpu.sh: the jit-against-no-jit checks failed on this JAX ($out/check.log)" >&2
    exit 4
  fi
  check_times="$started $(now)"
fi
args=(--preset "$preset" --seeds "$seeds" --out "$out/reproduce" --no-progress)
[[ -n $budget ]] && args+=(--steps "$budget")
[[ -n $episodes ]] && args+=(--episodes "$episodes")
started=$(now)
set +e
"$python" -m modqn reproduce "${args[@]}" 2>&1 | tee "$out/reproduce.log"
status=${PIPESTATUS[0]}
set -e
"$python" - "$out" "$status" "$started $(now)" "$check_times" <<'PY'
import json, sys
from pathlib import Path

out, status = Path(sys.argv[1]), int(sys.argv[2])
def seconds(times):
    a, b = map(float, times.split()) if times else (None, None)
    return None if a is None else round(b - a, 1)
timing = {"check_s": seconds(sys.argv[4]), "reproduce_s": seconds(sys.argv[3]),
          "reproduce_exit_status": status}
results = out / "reproduce" / "results.json"
if results.exists():
    timing["reproduce_phases_s"] = json.loads(results.read_text())["seconds"]
for variant in ("dv", "nodv"):
    run = out / "reproduce" / variant / "run.json"
    if run.exists():
        info = json.loads(run.read_text())
        timing[variant] = {"steps_done": info["steps_done"], **info.get("timing", {})}
(out / "timing.json").write_text(json.dumps(timing, indent=2) + "\n")
print(json.dumps(timing, indent=2))
PY
exit "$status"
