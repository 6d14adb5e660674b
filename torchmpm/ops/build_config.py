"""Build flags and sources of the ``torchmpm._C`` extension.

The single place setup.py (ahead-of-time), ``.ci/compile_cuda.sh`` and
:mod:`torchmpm.ops.extension` (the source hash of a loaded build) read them from.
Importable without torch's extension machinery having run and without importing
the torchmpm package: setup.py and the script load it by path
(``torchmpm/ops/build_config.py``), so it imports nothing from torchmpm.
"""
from __future__ import annotations

import hashlib
import os
import platform
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]  # the repository root: torchmpm/ops/build_config.py
CSRC = ROOT / "csrc"

CPU_SOURCES = ["csrc/ops.cpp", "csrc/cpu/step_cpu.cpp", "csrc/cpu/step_cpu_viscous.cpp",
               "csrc/cpu/step_cpu_impulse.cpp", "csrc/cpu/step_cpu_fields.cpp", "csrc/cpu/actuation_cpu.cpp",
               "csrc/cpu/open_loop_cpu.cpp", "csrc/cpu/rigid_body_cpu.cpp"]
# step_cuda.cu: op glue and registration; the kernels, one file per dtype so
# that nvcc compiles them in parallel (csrc/cuda/step_cuda.h).
CUDA_SOURCES = ["csrc/cuda/step_cuda.cu", "csrc/cuda/step_cuda_float.cu", "csrc/cuda/step_cuda_double.cu"]
INCLUDE_DIRS = ["csrc/include"]

# -fopenmp on both compile and link: without it at::parallel_for runs on one thread.
# -Werror=switch: a switch over an enum (materials, collider kinds) must name every enumerator.
CXX_FLAGS = ["-O3", "-fopenmp", "-Werror=switch", "-DTORCHMPM_SOURCE_HASH=\"{hash}\""]
LINK_FLAGS = ["-fopenmp"]
NVCC_FLAGS = ["-O3", "--expt-relaxed-constexpr", "-lineinfo", "-Xcompiler=-Werror=switch",
              "-DTORCHMPM_SOURCE_HASH=\"{hash}\""]
DEFAULT_CUDA_ARCHS = "8.0;9.0"


def source_hash(with_cuda: bool, root: Path = ROOT) -> str:
    """Hash of the csrc/ files a build compiles (csrc/cuda only when it has CUDA).

    A loaded extension stamped with another hash is stale.
    """
    h = hashlib.sha256()
    for path in sorted((root / "csrc").rglob("*")):
        rel = path.relative_to(root)
        if not path.is_file() or path.suffix not in {".h", ".cpp", ".cu", ".cuh"}:
            continue
        if rel.parts[1] == "cuda" and not with_cuda:
            continue
        h.update(str(rel).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def want_cuda() -> bool:
    """CUDA is built when torch has CUDA and nvcc exists; TORCHMPM_WITH_CUDA=0/1 forces it."""
    forced = os.environ.get("TORCHMPM_WITH_CUDA")
    if forced is not None:
        return forced.strip() not in ("0", "", "false", "False")
    import torch  # noqa: PLC0415 (only needed for the decision)

    if torch.version.cuda is None:
        return False
    from torch.utils.cpp_extension import CUDA_HOME  # noqa: PLC0415

    return CUDA_HOME is not None or shutil.which("nvcc") is not None


def configure_cuda_archs() -> None:
    """With no GPU visible and no arch list, torch's build fails: default to 8.0;9.0."""
    if os.environ.get("TORCH_CUDA_ARCH_LIST"):
        return
    import torch  # noqa: PLC0415

    if not torch.cuda.is_available():
        os.environ["TORCH_CUDA_ARCH_LIST"] = DEFAULT_CUDA_ARCHS


def flags(with_cuda: bool) -> dict:
    """Compiler flags with the source hash filled in."""
    hsh = source_hash(with_cuda)
    cxx = [f.format(hash=hsh) for f in CXX_FLAGS]
    nvcc = [f.format(hash=hsh) for f in NVCC_FLAGS]
    # Tuned for the building machine (the extension is built where it runs);
    # TORCHMPM_NATIVE=0 gives a portable x86-64 build.
    if os.environ.get("TORCHMPM_NATIVE", "1") != "0" and platform.machine() in ("x86_64", "AMD64"):
        cxx.append("-march=native")
    if with_cuda:
        cxx.append("-DTORCHMPM_WITH_CUDA")
        nvcc.append("-DTORCHMPM_WITH_CUDA")
    return {"cxx": cxx, "nvcc": nvcc}


def nvcc_check_flags() -> list:
    """nvcc flags of a compile-only check of one .cu (``.ci/compile_cuda.sh``), without arch flags.

    The release build's flags (:data:`NVCC_FLAGS`, torch's common nvcc flags, the
    include dirs) with the source hash stubbed: no CUDA build of torch needed.
    """
    from torch.utils.cpp_extension import COMMON_NVCC_FLAGS, include_paths  # noqa: PLC0415

    out = ["-c", "-std=c++20", *COMMON_NVCC_FLAGS, *(f.format(hash="compile-check") for f in NVCC_FLAGS),
           "-DTORCHMPM_WITH_CUDA", "--compiler-options", "-fPIC"]
    out += [f"-I{ROOT / d}" for d in INCLUDE_DIRS] + [f"-I{CSRC}"]
    out += [f"-I{p}" for p in include_paths()]
    return out


if __name__ == "__main__":
    import sys

    if sys.argv[1:] == ["nvcc-check-flags"]:
        print("\n".join(nvcc_check_flags()))
    elif sys.argv[1:] == ["cuda-sources"]:
        print("\n".join(CUDA_SOURCES))
    else:
        sys.exit("usage: python torchmpm/ops/build_config.py nvcc-check-flags | cuda-sources")
