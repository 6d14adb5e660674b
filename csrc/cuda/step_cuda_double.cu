// float64 instantiations of the CUDA step (dim 2 and 3).
#include "step_cuda_impl.cuh"

TORCHMPM_INSTANTIATE_CUDA_STEP(double, 2)
TORCHMPM_INSTANTIATE_CUDA_STEP(double, 3)
