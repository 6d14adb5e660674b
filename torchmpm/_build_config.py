"""Build flags and sources of the ``torchmpm._C`` extension.

The single place setup.py (ahead-of-time) and :func:`torchmpm._ext.jit_build`
read them from. Importable without torch's extension machinery having run and
without importing the torchmpm package (setup.py loads it by path).
"""
from __future__ import annotations

import hashlib
import os
import platform
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CSRC = ROOT / "csrc"

CPU_SOURCES = ["csrc/ops.cpp", "csrc/cpu/step_cpu.cpp"]
# step_cuda.cu: op glue and registration; the kernels, one file per dtype so
# that nvcc compiles them in parallel (csrc/cuda/step_cuda.h).
CUDA_SOURCES = ["csrc/cuda/step_cuda.cu", "csrc/cuda/step_cuda_float.cu", "csrc/cuda/step_cuda_double.cu"]
INCLUDE_DIRS = ["csrc/include"]

# -fopenmp on both compile and link: without it at::parallel_for runs on one thread.
CXX_FLAGS = ["-O3", "-fopenmp", "-DTORCHMPM_SOURCE_HASH=\"{hash}\""]
LINK_FLAGS = ["-fopenmp"]
NVCC_FLAGS = ["-O3", "--expt-relaxed-constexpr", "-lineinfo", "-DTORCHMPM_SOURCE_HASH=\"{hash}\""]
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
