// The plain parameter struct every step kernel (CPU and CUDA) takes.
#pragma once

#include <cstdint>

#include "boundary.h"
#include "colliders.h"
#include "stencil.h"

namespace torchmpm {

template <typename T>
struct StepParams {
  T dx, inv_dx, dt;
  T gravity[3];
  int res[3];          // nodes per axis
  int64_t n_nodes;     // prod(res): nodes of one batch element's grid
  BoundaryParams boundary;
  ColliderSet<T> colliders;  // count 0: none
  int material;        // Material enum, or -1: one per particle (StepInputs::material_id)
  int64_t batch, n_particles;
  bool has_actuation;
  bool has_viscosity;  // StepInputs::viscosity given (Kelvin-Voigt damping, viscosity.h)
};

// Raw views of one step's input tensors, [B*N] particles flat (b*N + p), each
// contiguous; S is null without actuation. The material inputs (particle_material.h):
// material_id [B*N] (null unless p.material < 0), plastic [B*N, 5] and Jp [B*N]
// (null when not given); viscosity [B*N], the Kelvin-Voigt eta_p (null when not
// given: no viscous stress).
template <typename T>
struct StepInputs {
  const T *x, *v, *C, *F, *mass, *volume, *mu, *lam, *S;
  const int32_t* material_id;
  const T *plastic, *Jp;
  const T* viscosity;
};

// Which input gradients the caller wants; the rest is not computed. plastic:
// the [B, N, 5] plastic parameters; Jp: snow's state; viscosity: eta_p.
struct GradMask {
  bool x, v, C, F, mass, volume, mu, lam, actuation, plastic, Jp, viscosity;
};

}  // namespace torchmpm
