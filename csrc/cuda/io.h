// Raw-pointer views of one step's tensors, shared by the CUDA op glue
// (step_cuda.cu), the kernels (kernels.cuh) and the host pipeline
// (pipeline.cuh). No CUDA headers: the glue includes it from plain host code.
#pragma once

#include <cstdint>

#include "torchmpm/multi_field.h"
#include "torchmpm/step_math.h"

namespace torchmpm {
namespace gpu {

// Step inputs (step_params.h).
template <typename T>
using ParticleIn = StepInputs<T>;

// Outputs of the forward; F_trial (G2P's F*) and Jp are null when the step has none.
template <typename T>
struct StateOut {
  T *x, *v, *C, *F, *F_trial, *Jp;
};

// Cotangents of the forward's outputs (the backward's grad_x ... grad_F, grad_Jp;
// Jp may be null). On the material path the kernels read F as dL/dF*.
template <typename T>
struct Cotangents {
  const T *x, *v, *C, *F, *Jp;
};

// Gradients of the backward; a pointer is null when its GradMask entry is false.
// colliders: [param batch][count][kStride] (include/torchmpm/colliders.h), null
// when no collider needs a gradient.
template <typename T>
struct GradsOut {
  T *x, *v, *C, *F, *mass, *volume, *mu, *lam, *S;
  T* colliders;
  T *plastic, *Jp, *viscosity;
};

// The fields of a step (multi-field contact): field [B*N] int32 in [0, K) and
// the contact (friction [K, K] on the device); field null: none.
template <typename T>
struct FieldsIO {
  const int32_t* field = nullptr;
  FieldContact<T> contact{1, nullptr, T(0), false};
};

// impulse: [B][count][ImpulseLayout::kStride], the impulse each collider
// receives (null: not wanted).
template <typename T>
struct ForwardIO {
  ParticleIn<T> in;
  StateOut<T> out;
  T* impulse = nullptr;
  FieldsIO<T> fields;
};

// F_trial: the forward's G2P F* (null off the material path); gF_star: scratch
// [B*N, D, D] for dL/dF* on the material path.
template <typename T>
struct BackwardIO {
  ParticleIn<T> in;
  Cotangents<T> gout;
  GradsOut<T> grads;
  GradMask need;
  const T* F_trial;
  T* gF_star;
  const T* g_impulse = nullptr;  // the impulses' cotangents, as ForwardIO::impulse (null: none)
  FieldsIO<T> fields;
  T* g_friction = nullptr;  // dL/d field_friction [K, K], entries k < l (null: not wanted)
};

}  // namespace gpu
}  // namespace torchmpm
