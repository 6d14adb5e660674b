// Host-side glue of the colliders, shared by the CPU and CUDA drivers: checks
// the op's collider_params / collider_data and builds the ColliderSet the
// kernels read, and the gradient buffer the backward fills.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>
#include <c10/util/Optional.h>

#include <cmath>
#include <cstdint>

#include "torchmpm/colliders.h"

namespace torchmpm {

inline bool has_colliders(const c10::optional<at::Tensor>& params) {
  return params.has_value() && params->defined() && params->size(1) > 0;
}

// collider_params: [Bp, K, kStride] with Bp 1 or B, x's dtype and device,
// contiguous; collider_data: 1D samples like x, or undefined when no collider
// is sampled. On the CPU, also checks each row's kind, friction and that its
// samples lie inside collider_data (on a GPU that would cost a sync; the
// Python side builds the rows).
inline void check_colliders(const c10::optional<at::Tensor>& params, const c10::optional<at::Tensor>& data,
                            const at::Tensor& x) {
  using L = ColliderLayout;
  if (!(params.has_value() && params->defined())) return;
  const at::Tensor& P = *params;
  const int64_t B = x.size(0), D = x.size(2);
  TORCH_CHECK(P.dim() == 3 && (P.size(0) == 1 || P.size(0) == B) && P.size(2) == L::kStride,
              "torchmpm: collider_params must have shape [1 or B, K, ", L::kStride, "] with B = ", B, ", got ",
              P.sizes());
  TORCH_CHECK(P.scalar_type() == x.scalar_type(), "torchmpm: collider_params has dtype ", P.scalar_type(),
              " but x has ", x.scalar_type());
  TORCH_CHECK(P.device() == x.device(), "torchmpm: collider_params is on ", P.device(), " but x is on ", x.device());
  TORCH_CHECK(P.is_contiguous(), "torchmpm: collider_params must be contiguous");
  const bool has_data = data.has_value() && data->defined();
  if (has_data) {
    TORCH_CHECK(data->dim() == 1 && data->scalar_type() == x.scalar_type() && data->device() == x.device() &&
                    data->is_contiguous(),
                "torchmpm: collider_data must be a contiguous 1D tensor with x's dtype and device, got ",
                data->sizes(), " ", data->scalar_type(), " on ", data->device());
  }
  if (!P.is_cpu()) return;
  const int64_t n_data = has_data ? data->numel() : 0;
  const at::Tensor Pd = P.to(at::kDouble);
  const double* rows = Pd.data_ptr<double>();
  for (int64_t i = 0; i < P.size(0) * P.size(1); ++i) {
    const double* r = rows + i * L::kStride;
    const double kind = r[L::kKind], f = r[L::kFriction];
    TORCH_CHECK(kind >= 0 && kind < double(kColliderKindCount) && kind == std::floor(kind), "torchmpm: collider row ",
                i, " has unknown kind ", kind);
    TORCH_CHECK(f >= 0, "torchmpm: collider row ", i, " has friction ", f, "; expected >= 0 or inf");
    const double* s = r + L::kShape;
    // The samples a sampled shape reads: [offset, offset + count).
    int64_t offset = -1, count = 1;
    int axes = 0;
    const double* counts = nullptr;
    switch (static_cast<ColliderKind>(static_cast<int>(kind))) {
      case kHeightField:
        offset = static_cast<int64_t>(s[ShapeField::kHeightField_sample_offset]);
        counts = s + ShapeField::kHeightField_count;
        axes = static_cast<int>(D) - 1;
        break;
      case kSdfGrid:
        offset = static_cast<int64_t>(s[ShapeField::kSdfGrid_sample_offset]);
        counts = s + ShapeField::kSdfGrid_count;
        axes = static_cast<int>(D);
        break;
      case kHalfSpace:
      case kSphere:
      case kBox:
      case kCapsule:
        break;
    }
    for (int d = 0; d < axes; ++d) count *= static_cast<int64_t>(counts[d]);
    for (int d = 0; d < axes; ++d) TORCH_CHECK(counts[d] >= 2, "torchmpm: collider row ", i, " has fewer than 2 samples");
    if (offset >= 0)
      TORCH_CHECK(offset + count <= n_data, "torchmpm: collider row ", i, " reads samples [", offset, ", ",
                  offset + count, ") but collider_data has ", n_data);
  }
}

template <typename T>
ColliderSet<T> collider_set(const c10::optional<at::Tensor>& params, const c10::optional<at::Tensor>& data) {
  ColliderSet<T> s;
  if (!has_colliders(params)) return s;
  s.params = params->data_ptr<T>();
  s.data = (data.has_value() && data->defined()) ? data->data_ptr<T>() : nullptr;
  s.count = static_cast<int>(params->size(1));
  s.batch = params->size(0);
  return s;
}

}  // namespace torchmpm
