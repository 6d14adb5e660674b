// Batches of kLanes<T> sorted particles for the CPU passes: which particles, their
// stencils, and the material stress on lanes.
#pragma once

#include "parallel.h"

#include <algorithm>
#include <limits>
#include <vector>

#include "binning.h"
#include "lanes.h"
#include "torchmpm/materials.h"
#include "torchmpm/step_params.h"
#include "workspace.h"

namespace torchmpm {
namespace cpu {

// One batch: sorted positions [j0, j0 + n), n <= L, all of batch element b.
// Padding lanes (l >= n) repeat the last particle: they compute the same
// values, their stores write the same bits to the same place.
template <typename T, int D>
struct LaneBatch {
  static constexpr int L = kLanes<T>;
  using V = Lanes<T, L>;
  int64_t b, j0;
  int n;
  LaneIndex<L> j;  // sorted positions
  LaneIndex<L> i;  // flat particle indices b * N + p
  LaneStencil<V, D> s;
  LaneIndex<L> base;  // linear index of the stencil's base node in b's grid
};

// Fills the batch's indices and stencils from positions x [B*N, D]. Every
// particle has passed binning, so x / dx - 0.5 >= 0 and truncation is floor;
// the arithmetic is make_stencil's, so lanes and scalar code agree bitwise.
template <typename T, int D>
void load_lane_batch(const StepParams<T>& p, const Bins& bins, const T* x, LaneBatch<T, D>& lb) {
  constexpr int L = LaneBatch<T, D>::L;
  using V = typename LaneBatch<T, D>::V;
  for (int l = 0; l < L; ++l) {
    const int64_t jj = lb.j0 + std::min(l, lb.n - 1);
    lb.j.v[l] = static_cast<int32_t>(jj);
    lb.i.v[l] = static_cast<int32_t>(bins.order[jj]);
  }
  Vec<V, D> xv;
  gather_lanes(xv, x, lb.i);
  LaneIndex<L> lin = LaneIndex<L>::of(typename LaneIndex<L>::vec_t{});
  for (int d = 0; d < D; ++d) {
    const V xs = xv[d] * V(p.inv_dx);
    const LaneIndex<L> bi = truncate_to_index(xs - V(T(0.5)));
    const V f = xs - index_to_lanes<T, L>(bi);
    lb.s.fx[d] = f;
    bspline_weights(f, lb.s.w[0][d], lb.s.w[1][d], lb.s.w[2][d]);
    lin = lin * p.res[d] + bi;
  }
  lb.base = lin;
}

// Calls fn(batch) for every batch of every batch element, batches in parallel.
template <typename T, int D, typename Fn>
void for_each_lane_batch(const StepParams<T>& p, const Bins& bins, const T* x, int64_t grain_particles, Fn&& fn) {
  constexpr int L = kLanes<T>;
  const int64_t N = p.n_particles, per_b = (N + L - 1) / L, total = p.batch * per_b;
  const int64_t grain = p.batch * N < 2 * grain_particles ? total : std::max<int64_t>(grain_particles / L, 1);
  step_parallel_for(0, total, grain, [&](int64_t lo, int64_t hi) {
    LaneBatch<T, D> lb{};
    for (int64_t t = lo; t < hi; ++t) {
      lb.b = t / per_b;
      lb.j0 = lb.b * N + (t % per_b) * L;
      lb.n = static_cast<int>(std::min<int64_t>(L, (lb.b + 1) * N - lb.j0));
      load_lane_batch<T, D>(p, bins, x, lb);
      fn(lb);
    }
  });
}

// for_each_lane_batch over the n_elements grids of bins (bin_particles_by:
// with fields, each field's grid of each batch element), which hold different
// numbers of particles: element e's are the sorted positions from
// plane_start[e res[0]] on, and its batches have lb.b = e.
template <typename T, int D, typename Fn>
void for_each_lane_batch_by_element(const StepParams<T>& p, const Bins& bins, const T* x, int64_t n_elements,
                                    int64_t grain_particles, Fn&& fn) {
  constexpr int L = kLanes<T>;
  const int64_t R0 = p.res[0];
  std::vector<int64_t> first(static_cast<size_t>(n_elements + 1), 0);  // each element's first batch
  for (int64_t e = 0; e < n_elements; ++e) {
    const int64_t n = bins.plane_start[(e + 1) * R0] - bins.plane_start[e * R0];
    first[e + 1] = first[e] + (n + L - 1) / L;
  }
  const int64_t total = first[n_elements];
  const int64_t grain = bins.size < 2 * grain_particles ? total : std::max<int64_t>(grain_particles / L, 1);
  step_parallel_for(0, total, grain, [&](int64_t lo, int64_t hi) {
    LaneBatch<T, D> lb{};
    int64_t e = std::upper_bound(first.begin(), first.end(), lo) - first.begin() - 1;
    for (int64_t t = lo; t < hi; ++t) {
      while (t >= first[e + 1]) ++e;
      const int64_t end = bins.plane_start[(e + 1) * R0];
      lb.b = e;
      lb.j0 = bins.plane_start[e * R0] + (t - first[e]) * L;
      lb.n = static_cast<int>(std::min<int64_t>(L, end - lb.j0));
      load_lane_batch<T, D>(p, bins, x, lb);
      fn(lb);
    }
  });
}

// NaN on every lane: what a lane dispatch gives a model without a lane path
// (unreachable: such models take the material path), never another model's value.
template <typename T, int D, int L>
Mat<Lanes<T, L>, D> lane_nan() {
  Mat<Lanes<T, L>, D> M;
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) M(i, j) = Lanes<T, L>(std::numeric_limits<T>::quiet_NaN());
  return M;
}

// Stress of a batch (P_mat(F) + F S), on the lanes: fixed corotated's polar
// rotation is closed-form in 2D and a branch-free lane iteration in 3D (polar.h).
template <typename T, int D, int L>
Mat<Lanes<T, L>, D> lane_total_pk1(const StepParams<T>& p, const Mat<Lanes<T, L>, D>& F, const Lanes<T, L>& mu,
                                   const Lanes<T, L>& lam, const Mat<Lanes<T, L>, D>* S) {
  using V = Lanes<T, L>;
  Mat<V, D> P = Mat<V, D>::zero();
  switch (static_cast<Material>(p.material)) {
    case kFixedCorotated:
      P = fixed_corotated_pk1<V, D>(F, mu, lam);
      break;
    case kLinear:
      P = linear_pk1<V, D>(F, mu, lam);
      break;
    case kNeoHookean:
      P = neo_hookean_pk1<V, D>(F, mu, lam);
      break;
    case kFluid:
    case kSnow:
    case kSand:
    case kVonMises:
    case kNumMaterials:
      // No lane path (has_lane_path): these run the material path, never this one.
      P = lane_nan<T, D, L>();
      break;
  }
  if (S != nullptr) P = P + matmul(F, *S);
  return P;
}

// Adds the material's VJP with cotangent gP into gF, gmu, glam (pk1_vjp), as
// lane_total_pk1 splits the work.
template <typename T, int D, int L>
void lane_pk1_vjp(const StepParams<T>& p, const Mat<Lanes<T, L>, D>& F, const Lanes<T, L>& mu,
                  const Lanes<T, L>& lam, const Mat<Lanes<T, L>, D>& gP, Mat<Lanes<T, L>, D>& gF, Lanes<T, L>& gmu,
                  Lanes<T, L>& glam) {
  switch (static_cast<Material>(p.material)) {
    case kFixedCorotated:
      fixed_corotated_pk1_vjp<Lanes<T, L>, D>(F, mu, lam, gP, gF, gmu, glam);
      break;
    case kLinear:
      linear_pk1_vjp<Lanes<T, L>, D>(F, mu, lam, gP, gF, gmu, glam);
      break;
    case kNeoHookean:
      neo_hookean_pk1_vjp<Lanes<T, L>, D>(F, mu, lam, gP, gF, gmu, glam);
      break;
    case kFluid:
    case kSnow:
    case kSand:
    case kVonMises:
    case kNumMaterials:
      gF = lane_nan<T, D, L>();
      break;
  }
}

}  // namespace cpu
}  // namespace torchmpm
