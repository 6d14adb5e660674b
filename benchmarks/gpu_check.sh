#!/usr/bin/env bash
# One script for a GPU machine without network: build torchmpm with its CUDA
# kernels, run the CUDA tests, run compute-sanitizer on a small step, benchmark
# the docs/benchmarks.md (scenes) scenes, print a summary. Budgeted to finish in under 8
# minutes on an H100 (each phase gets at most what is left of DEADLINE_S).
#
#   bash benchmarks/gpu_check.sh
#   DEADLINE_S=900 SANITIZE=0 bash benchmarks/gpu_check.sh
#
# Logs and bench.json go to $OUT (if set) or /tmp/torchmpm_gpu_check. Exits
# non-zero if any phase failed; later phases still run.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-$(command -v python || command -v python3)}
OUT_DIR=${OUT:-/tmp/torchmpm_gpu_check}
mkdir -p "$OUT_DIR"
DEADLINE_S=${DEADLINE_S:-460}
T0=$(date +%s)
declare -a SUMMARY=()
FAILED=0

elapsed() { echo $(( $(date +%s) - T0 )); }
# Seconds a phase may take: its own cap, or what is left before the deadline.
budget() {
  local left=$(( DEADLINE_S - $(elapsed) ))
  (( left < 5 )) && left=5
  (( $1 < left )) && echo "$1" || echo "$left"
}
phase() { echo; echo "=== [$(elapsed) s] $*"; }
# run NAME CAP_S CMD...: runs CMD under a timeout, logs to $OUT_DIR/NAME.log.
run() {
  local name=$1 cap=$2; shift 2
  local t=$(budget "$cap") start=$(date +%s) rc=0
  phase "$name (timeout ${t} s): $*"
  timeout --kill-after=10 "$t" "$@" 2>&1 | tee "$OUT_DIR/$name.log" || rc=${PIPESTATUS[0]}
  local took=$(( $(date +%s) - start ))
  local status="ok"
  if (( rc == 124 || rc == 137 )); then status="TIMEOUT"; elif (( rc != 0 )); then status="FAIL (rc $rc)"; fi
  [[ $status != ok ]] && FAILED=1
  SUMMARY+=("| $name | $status | $took s |")
  return 0
}

phase "environment"
nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.max.sm --format=csv 2>/dev/null || echo "(no nvidia-smi)"
"$PY" - <<'EOF'
import torch
print("torch", torch.__version__, "CUDA", torch.version.cuda, "available", torch.cuda.is_available())
if torch.cuda.is_available():
    print("device", torch.cuda.get_device_name(0), "capability", torch.cuda.get_device_capability(0))
EOF
command -v nvcc >/dev/null && nvcc --version | tail -1 || echo "(no nvcc on PATH)"

if [[ -z "${TORCH_CUDA_ARCH_LIST:-}" ]]; then
  TORCH_CUDA_ARCH_LIST=$("$PY" -c "import torch; c = torch.cuda.get_device_capability(0); print(f'{c[0]}.{c[1]}')" \
                         2>/dev/null || echo "9.0")
fi
export TORCH_CUDA_ARCH_LIST
export MAX_JOBS=${MAX_JOBS:-$(nproc)}
export TORCHMPM_WITH_CUDA=1

# In place (what the tests and the benchmark import from the repository root):
# needs no network and no package metadata, unlike pip install -e.
cat >"$OUT_DIR/build.sh" <<EOF
set -euo pipefail
"$PY" setup.py -q build_ext --inplace
"$PY" -c "import torchmpm; assert torchmpm.built_with_cuda(), 'built without CUDA'; print('torchmpm loaded, CUDA kernels: yes')"
EOF
echo "TORCH_CUDA_ARCH_LIST=$TORCH_CUDA_ARCH_LIST MAX_JOBS=$MAX_JOBS TORCHMPM_WITH_CUDA=1"
run build 300 bash "$OUT_DIR/build.sh"

if [[ $FAILED -eq 0 ]]; then
  run test_cuda 200 "$PY" -m pytest tests/test_cuda.py -q -p no:cacheprovider -rf --tb=short

  run bench 150 "$PY" benchmarks/bench_gpu.py --json "$OUT_DIR/bench.json"

  # Batches on a CPU with more than the 2 cores of the development
  # machines: the walker batch's cost per environment at 4 threads and at
  # torch's default (all cores), B = 16 against B = 1.
  run cpu_batch 90 "$PY" benchmarks/bench_batch.py --batches 1,16 --threads 1,4,0 --repeats 5 --markdown

  if [[ "${SANITIZE:-1}" != "0" ]] && command -v compute-sanitizer >/dev/null; then
    cat >"$OUT_DIR/sanitize_step.py" <<'EOF'
# A few forward + backward steps, dim 2 and 3, float32 and float64, walls hit.
import sys
import torch
sys.path.insert(0, "tests")
import torchmpm
from helpers import random_inputs, step_kwargs
for dim in (2, 3):
    for dtype in (torch.float32, torch.float64):
        inp = random_inputs(dim, B=2, N=200, dtype=dtype, device="cuda", lo=0.15, hi=0.8, seed=dim)
        leaves = {k: t.clone().requires_grad_() for k, t in inp.items() if t is not None}
        s = (leaves["x"], leaves["v"], leaves["C"], leaves["F"])
        for _ in range(2):
            s = torchmpm.mpm_step(*s, mass=leaves["mass"], volume=leaves["volume"], mu=leaves["mu"],
                                  lam=leaves["lam"], actuation=leaves["actuation"],
                                  **step_kwargs(dim, grid=12, dt=1e-3, bound=2, friction=0.5,
                                                material="fixed_corotated"))
        sum(t.sum() for t in s).backward()
torch.cuda.synchronize()
print("sanitized steps ran")
EOF
    run memcheck 90 compute-sanitizer --tool memcheck --error-exitcode 3 --print-limit 20 \
      "$PY" "$OUT_DIR/sanitize_step.py"
    run racecheck 90 compute-sanitizer --tool racecheck --error-exitcode 3 --print-limit 20 \
      "$PY" "$OUT_DIR/sanitize_step.py"
  else
    SUMMARY+=("| sanitizers | skipped | 0 s |")
  fi

  # The other test files' CUDA parametrisations (devices() includes "cuda").
  run tests_other_cuda 120 "$PY" -m pytest tests -q -p no:cacheprovider -k cuda --ignore=tests/test_cuda.py -rf --tb=short
fi

phase "summary (total $(elapsed) s)"
echo "| phase | status | time |"
echo "|---|---|---|"
for line in "${SUMMARY[@]}"; do echo "$line"; done
if [[ -f "$OUT_DIR/bench.log" ]]; then
  echo
  grep -E "^(GPU:|\||- )" "$OUT_DIR/bench.log" || true
fi
if [[ -f "$OUT_DIR/cpu_batch.log" ]]; then
  echo
  echo "CPU batch (bench_batch.py, $(nproc) cores):"
  grep -E "^(\||threads |- the cores)" "$OUT_DIR/cpu_batch.log" || true
fi
if [[ -f "$OUT_DIR/test_cuda.log" ]]; then
  echo
  echo "test_cuda: $(grep -E "passed|failed|error" "$OUT_DIR/test_cuda.log" | tail -1)"
fi
exit $FAILED
