"""Builds torchmpm and its extension torchmpm._C (CPU always, CUDA when available).

    pip install --no-build-isolation -e .

TORCHMPM_WITH_CUDA=0/1 forces the CUDA part off/on; TORCHMPM_NATIVE=0 drops -march=native.
"""
import importlib.util
from pathlib import Path

from setuptools import find_packages, setup
from torch.utils.cpp_extension import BuildExtension, CppExtension, CUDAExtension

ROOT = Path(__file__).resolve().parent
# By path: setup.py runs before torchmpm is importable.
_spec = importlib.util.spec_from_file_location("build_config", ROOT / "torchmpm" / "ops" / "build_config.py")
cfg = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(cfg)

with_cuda = cfg.want_cuda()
if with_cuda:
    cfg.configure_cuda_archs()
flags = cfg.flags(with_cuda)
sources = cfg.CPU_SOURCES + (cfg.CUDA_SOURCES if with_cuda else [])
Ext = CUDAExtension if with_cuda else CppExtension
ext = Ext(
    name="torchmpm._C",
    sources=sources,
    include_dirs=[str(ROOT / d) for d in cfg.INCLUDE_DIRS],
    extra_compile_args=flags if with_cuda else flags["cxx"],
    extra_link_args=cfg.LINK_FLAGS,
)

setup(
    name="torchmpm",
    version="0.1.0",
    description="Differentiable MLS-MPM soft-body simulation for PyTorch (ChainQueen)",
    packages=find_packages(include=["torchmpm", "torchmpm.*"]),
    python_requires=">=3.10",  # keyword-only dataclass fields (torchmpm.materials)
    install_requires=["torch", "numpy"],
    extras_require={
        "mesh": ["trimesh", "scipy"],
        "video": ["imageio", "imageio-ffmpeg"],
        "rl": ["gymnasium>=1.1"],
        "test": ["pytest", "trimesh", "scipy", "imageio", "imageio-ffmpeg", "gymnasium>=1.1"],
        "all": ["ninja", "pytest", "trimesh", "scipy", "imageio", "imageio-ffmpeg", "gymnasium>=1.1"],
    },
    ext_modules=[ext],
    cmdclass={"build_ext": BuildExtension.with_options(use_ninja=True)},
)
