#!/usr/bin/env bash
# Compile-only check of every .cu under csrc/ with nvcc: no GPU and no CUDA
# build of torch needed (a CPU torch wheel ships the c10/cuda headers).
#
#   .ci/compile_cuda.sh            # sm_80 + sm_90, as the release build
#   CUDA_ARCHS="90" .ci/compile_cuda.sh
#   PTXAS_VERBOSE=1 .ci/compile_cuda.sh   # registers / spills per kernel
#
# Exits non-zero, naming the file, on any compile error.
set -euo pipefail
cd "$(dirname "$0")/.."

NVCC=${NVCC:-nvcc}
PYTHON=${PYTHON:-$(command -v python3 || command -v python)}
ARCHS=${CUDA_ARCHS:-"80 90"}

command -v "$NVCC" >/dev/null || { echo "compile_cuda: nvcc not found (set NVCC)" >&2; exit 2; }

# The release build's nvcc flags and include dirs, from their one home.
mapfile -t FLAGS < <("$PYTHON" torchmpm/ops/build_config.py nvcc-check-flags)
for a in $ARCHS; do FLAGS+=(-gencode "arch=compute_${a},code=sm_${a}"); done
# A CPU wheel lacks the generated c10/cuda/impl/cuda_cmake_macros.h; it only
# holds export macros, which a compile-only check does not need.
TORCH_INC=$("$PYTHON" -c "from torch.utils.cpp_extension import include_paths; print(include_paths()[0])")
if [ ! -f "$TORCH_INC/c10/cuda/impl/cuda_cmake_macros.h" ]; then
  FLAGS+=(-DC10_CUDA_NO_CMAKE_CONFIGURE_FILE)
fi
if [ "${PTXAS_VERBOSE:-0}" = "1" ]; then FLAGS+=(-Xptxas -v); fi

TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT

mapfile -t SOURCES < <(find csrc -name '*.cu' | sort)
# Every .cu must be one the build compiles (torchmpm/ops/build_config.py CUDA_SOURCES).
BUILT=$("$PYTHON" torchmpm/ops/build_config.py cuda-sources)
for src in "${SOURCES[@]}"; do
  grep -qx "$src" <<<"$BUILT" || {
    echo "compile_cuda: $src is not in CUDA_SOURCES (torchmpm/ops/build_config.py)" >&2; exit 2; }
done
if [ "${#SOURCES[@]}" -eq 0 ]; then echo "compile_cuda: no .cu files under csrc/" >&2; exit 2; fi
echo "compile_cuda: $("$NVCC" --version | tail -1)"
echo "compile_cuda: archs: $ARCHS; ${#SOURCES[@]} file(s)"

failed=()
for src in "${SOURCES[@]}"; do
  obj="$TMP/$(echo "$src" | tr '/' '_').o"
  start=$(date +%s)
  if "$NVCC" "${FLAGS[@]}" --threads 0 -o "$obj" "$src" >"$TMP/log" 2>&1; then
    # torch's headers warn under some standards; show only our own warnings.
    if grep -E "^(csrc|\.\./csrc|$PWD/csrc)[^ ]*: warning|csrc/[^ ]*\([0-9]+\): warning" "$TMP/log" >/dev/null; then
      grep -E -A3 "csrc/[^ ]*(: |\([0-9]+\): )warning" "$TMP/log" || true
    fi
    if [ "${PTXAS_VERBOSE:-0}" = "1" ]; then grep -E "ptxas info|spill" "$TMP/log" || true; fi
    echo "compile_cuda: OK   $src ($(( $(date +%s) - start )) s)"
  else
    cat "$TMP/log" >&2
    echo "compile_cuda: FAIL $src" >&2
    failed+=("$src")
  fi
done

# Link consistency: every torchmpm symbol an object needs is defined by one of
# them (catches a declared but never instantiated cuda_forward<T, D>, say).
if [ "${#failed[@]}" -eq 0 ] && command -v nm >/dev/null; then
  nm --defined-only "$TMP"/*.o 2>/dev/null | awk 'NF >= 3 {print $3}' | sort -u >"$TMP/defined"
  nm -u "$TMP"/*.o 2>/dev/null | awk '{print $NF}' | grep '8torchmpm' \
    | sort -u >"$TMP/needed" || true
  missing=$(comm -23 "$TMP/needed" "$TMP/defined")
  if [ -n "$missing" ]; then
    echo "compile_cuda: FAIL link check: undefined torchmpm symbols:" >&2
    echo "$missing" | c++filt >&2
    failed+=("(link check)")
  else
    echo "compile_cuda: OK   link check ($(wc -l <"$TMP/needed") torchmpm symbols needed across objects, all defined)"
  fi
fi

if [ "${#failed[@]}" -ne 0 ]; then
  echo "compile_cuda: ${#failed[@]} file(s) failed: ${failed[*]}" >&2
  exit 1
fi
echo "compile_cuda: all ${#SOURCES[@]} file(s) compile"
