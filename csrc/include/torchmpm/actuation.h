// Actuation stress from per-channel activations (the stress the step takes as
// `actuation`; docs/physics.md "Actuation": its uniaxial, three-axis and
// pneumatic forms are each a per-slot basis, torchmpm/actuation.py):
//
//   S_p = strength * sum_k a[channel[p, k]] basis[p, k]      (a[n_act] = 0)
//
// and its vector-Jacobian products. One particle's row at a time, so CPU loops
// and device kernels share the formula; the sums run over k in slot order.
#pragma once

#include <cstdint>

#include "torchmpm/macros.h"

namespace torchmpm {

// The activation of slot `c` of one batch element: channel n_act is the always-zero pad.
template <typename T>
TMPM_HD T channel_activation(const T* a, int64_t c, int64_t n_act) {
  return c < n_act ? a[c] : T(0);
}

// S_p (DD = dim * dim entries) of one particle of one batch element.
//   a:       [n_act]         that element's activations
//   channel: [m]             the particle's slots (values in [0, n_act])
//   basis:   [m, DD]         the particle's per-slot stress directions
//   S:       [DD]            out
template <int DD, typename T>
TMPM_HD void actuation_stress_row(const T* a, const int64_t* channel, const T* basis, int64_t m, int64_t n_act,
                                  T strength, T* S) {
  constexpr int dd = DD;
  // Summed in registers, stored once: S may alias nothing the compiler can prove, and
  // reading back a just-stored row stalls store forwarding (3x slower on the CPU).
  T acc[dd];
  const T a0 = channel_activation(a, channel[0], n_act);
  for (int e = 0; e < dd; ++e) acc[e] = a0 * basis[e];
  for (int64_t k = 1; k < m; ++k) {
    const T ak = channel_activation(a, channel[k], n_act);
    for (int e = 0; e < dd; ++e) acc[e] += ak * basis[k * dd + e];
  }
  if (strength != T(1)) {  // x * 1 == x: skipping it changes no bit
    for (int e = 0; e < dd; ++e) acc[e] *= strength;
  }
  for (int e = 0; e < dd; ++e) S[e] = acc[e];
}

// d<gS, S_p> / d basis[p, k] for one batch element: strength * a[channel[p, k]] * gS.
// Added into grad_basis ([m, DD]) so that a caller sums over the batch in order.
template <int DD, typename T>
TMPM_HD void actuation_basis_vjp_row(const T* a, const int64_t* channel, const T* gS, int64_t m, int64_t n_act,
                                     T strength, T* grad_basis) {
  constexpr int dd = DD;
  for (int64_t k = 0; k < m; ++k) {
    const T ak = strength * channel_activation(a, channel[k], n_act);
    for (int e = 0; e < dd; ++e) grad_basis[k * dd + e] += ak * gS[e];
  }
}

// d<gS, S_p> / d a[channel[p, k]] = strength * <gS, basis[p, k]>, added into
// grad_a ([n_act]) for every used slot (the pad channel has no gradient).
template <int DD, typename T>
TMPM_HD void actuation_activation_vjp_row(const int64_t* channel, const T* basis, const T* gS, int64_t m,
                                          int64_t n_act, T strength, T* grad_a) {
  constexpr int dd = DD;
  for (int64_t k = 0; k < m; ++k) {
    const int64_t c = channel[k];
    if (c >= n_act) continue;
    T dot = T(0);
    for (int e = 0; e < dd; ++e) dot += gS[e] * basis[k * dd + e];
    grad_a[c] += strength * dot;
  }
}

}  // namespace torchmpm
