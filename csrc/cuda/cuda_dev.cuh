// The CUDA `Dev` of pipeline.cuh: the current stream of the input's device,
// cub for the scan, the caching allocator (at::empty) for every scratch buffer.
#pragma once

#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAFunctions.h>
#include <c10/cuda/CUDAStream.h>
#include <cuda_runtime.h>

#include <cub/device/device_radix_sort.cuh>
#include <cub/device/device_scan.cuh>

#include <cstdlib>

namespace torchmpm {
namespace gpu {

// Multiprocessor count per device, asked once (a driver query, not a sync).
inline int multiprocessors(int device) {
  static int cache[64] = {0};
  if (device < 0 || device >= 64) return 132;
  if (cache[device] == 0) {
    int n = 0;
    C10_CUDA_CHECK(cudaDeviceGetAttribute(&n, cudaDevAttrMultiProcessorCount, device));
    cache[device] = n > 0 ? n : 1;
  }
  return cache[device];
}

// TORCHMPM_CUDA_SKIP_GRID_CHECK=1 skips the per-step out-of-grid sync (and the
// error it raises); read per call so that tests can toggle it.
inline bool skip_grid_check_env() {
  const char* e = std::getenv("TORCHMPM_CUDA_SKIP_GRID_CHECK");
  return e != nullptr && e[0] != '\0' && !(e[0] == '0' && e[1] == '\0');
}

struct CudaDev {
  cudaStream_t stream;
  int device;

  static CudaDev current() {
    const int dev = c10::cuda::current_device();
    return CudaDev{c10::cuda::getCurrentCUDAStream(dev).stream(), dev};
  }

  template <typename... KArgs, typename... Args>
  void launch(void (*kernel)(KArgs...), unsigned grid, unsigned block, size_t smem, Args... args) {
    if (grid == 0) return;
    kernel<<<grid, block, smem, stream>>>(args...);
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  }

  void exclusive_scan(const int* in, int* out, int n, const at::TensorOptions& opts) {
    size_t bytes = 0;
    C10_CUDA_CHECK(cub::DeviceScan::ExclusiveSum(nullptr, bytes, in, out, n, stream));
    at::Tensor tmp = at::empty({static_cast<int64_t>(bytes) + 1}, opts.dtype(at::kByte));
    C10_CUDA_CHECK(cub::DeviceScan::ExclusiveSum(tmp.data_ptr(), bytes, in, out, n, stream));
  }

  // Stable (cub's LSD radix sort), on the low end_bit bits only.
  void sort_pairs(const unsigned* keys_in, unsigned* keys_out, const int* vals_in, int* vals_out, int n, int end_bit,
                  const at::TensorOptions& opts) {
    size_t bytes = 0;
    C10_CUDA_CHECK(cub::DeviceRadixSort::SortPairs(nullptr, bytes, keys_in, keys_out, vals_in, vals_out, n, 0,
                                                   end_bit, stream));
    at::Tensor tmp = at::empty({static_cast<int64_t>(bytes) + 1}, opts.dtype(at::kByte));
    C10_CUDA_CHECK(cub::DeviceRadixSort::SortPairs(tmp.data_ptr(), bytes, keys_in, keys_out, vals_in, vals_out, n, 0,
                                                   end_bit, stream));
  }

  // Off while the stream is being captured into a CUDA graph (a device->host
  // copy and a stream sync are illegal there) and with the env override.
  bool grid_check_enabled() {
    if (skip_grid_check_env()) return false;
    cudaStreamCaptureStatus status = cudaStreamCaptureStatusNone;
    C10_CUDA_CHECK(cudaStreamIsCapturing(stream, &status));
    return status == cudaStreamCaptureStatusNone;
  }

  void copy_to_host(void* dst, const void* src, size_t bytes) {
    C10_CUDA_CHECK(cudaMemcpyAsync(dst, src, bytes, cudaMemcpyDeviceToHost, stream));
    C10_CUDA_CHECK(cudaStreamSynchronize(stream));
  }

  // When the occupied-tile count is not known on the host (check skipped):
  // enough 64-thread blocks to fill every SM (at most 32 resident each); the
  // tile kernels stride through the occupied tiles.
  unsigned max_tile_blocks() { return static_cast<unsigned>(multiprocessors(device)) * 32u; }
};

}  // namespace gpu
}  // namespace torchmpm
