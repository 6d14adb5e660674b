// float32 instantiations of the CUDA step (dim 2 and 3).
#include "step_cuda_impl.cuh"

TORCHMPM_INSTANTIATE_CUDA_STEP(float, 2)
TORCHMPM_INSTANTIATE_CUDA_STEP(float, 3)
