// Small fixed-size vectors and matrices (dim 2 or 3), host and device.
#pragma once

#include <cmath>

#include "macros.h"

namespace torchmpm {

template <typename T, int D>
struct Vec {
  T a[D];
  TMPM_HD T& operator[](int i) { return a[i]; }
  TMPM_HD const T& operator[](int i) const { return a[i]; }
  TMPM_HD static Vec zero() {
    Vec r;
    for (int i = 0; i < D; ++i) r.a[i] = T(0);
    return r;
  }
  TMPM_HD static Vec load(const T* p) {
    Vec r;
    for (int i = 0; i < D; ++i) r.a[i] = p[i];
    return r;
  }
  TMPM_HD void store(T* p) const {
    for (int i = 0; i < D; ++i) p[i] = a[i];
  }
};

// Row-major D x D matrix; m(i, j) is row i, column j.
template <typename T, int D>
struct Mat {
  T a[D][D];
  TMPM_HD T& operator()(int i, int j) { return a[i][j]; }
  TMPM_HD const T& operator()(int i, int j) const { return a[i][j]; }
  TMPM_HD static Mat zero() {
    Mat r;
    for (int i = 0; i < D; ++i)
      for (int j = 0; j < D; ++j) r.a[i][j] = T(0);
    return r;
  }
  TMPM_HD static Mat identity() {
    Mat r = zero();
    for (int i = 0; i < D; ++i) r.a[i][i] = T(1);
    return r;
  }
  TMPM_HD static Mat load(const T* p) {
    Mat r;
    for (int i = 0; i < D; ++i)
      for (int j = 0; j < D; ++j) r.a[i][j] = p[i * D + j];
    return r;
  }
  TMPM_HD void store(T* p) const {
    for (int i = 0; i < D; ++i)
      for (int j = 0; j < D; ++j) p[i * D + j] = a[i][j];
  }
};

template <typename T, int D>
TMPM_HD Mat<T, D> operator+(const Mat<T, D>& x, const Mat<T, D>& y) {
  Mat<T, D> r;
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) r(i, j) = x(i, j) + y(i, j);
  return r;
}

template <typename T, int D>
TMPM_HD Mat<T, D> operator-(const Mat<T, D>& x, const Mat<T, D>& y) {
  Mat<T, D> r;
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) r(i, j) = x(i, j) - y(i, j);
  return r;
}

template <typename T, int D>
TMPM_HD Mat<T, D> operator*(T s, const Mat<T, D>& x) {
  Mat<T, D> r;
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) r(i, j) = s * x(i, j);
  return r;
}

template <typename T, int D>
TMPM_HD Mat<T, D> matmul(const Mat<T, D>& x, const Mat<T, D>& y) {
  Mat<T, D> r;
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) {
      T s = T(0);
      for (int k = 0; k < D; ++k) s += x(i, k) * y(k, j);
      r(i, j) = s;
    }
  return r;
}

// x * y^T
template <typename T, int D>
TMPM_HD Mat<T, D> matmul_nt(const Mat<T, D>& x, const Mat<T, D>& y) {
  Mat<T, D> r;
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) {
      T s = T(0);
      for (int k = 0; k < D; ++k) s += x(i, k) * y(j, k);
      r(i, j) = s;
    }
  return r;
}

// x^T * y
template <typename T, int D>
TMPM_HD Mat<T, D> matmul_tn(const Mat<T, D>& x, const Mat<T, D>& y) {
  Mat<T, D> r;
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) {
      T s = T(0);
      for (int k = 0; k < D; ++k) s += x(k, i) * y(k, j);
      r(i, j) = s;
    }
  return r;
}

template <typename T, int D>
TMPM_HD Mat<T, D> transpose(const Mat<T, D>& x) {
  Mat<T, D> r;
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) r(i, j) = x(j, i);
  return r;
}

template <typename T, int D>
TMPM_HD T trace(const Mat<T, D>& x) {
  T s = T(0);
  for (int i = 0; i < D; ++i) s += x(i, i);
  return s;
}

// Frobenius inner product <x, y> = sum_ij x_ij y_ij.
template <typename T, int D>
TMPM_HD T ddot(const Mat<T, D>& x, const Mat<T, D>& y) {
  T s = T(0);
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) s += x(i, j) * y(i, j);
  return s;
}

template <typename T, int D>
TMPM_HD Vec<T, D> matvec(const Mat<T, D>& m, const Vec<T, D>& v) {
  Vec<T, D> r;
  for (int i = 0; i < D; ++i) {
    T s = T(0);
    for (int k = 0; k < D; ++k) s += m(i, k) * v[k];
    r[i] = s;
  }
  return r;
}

// m^T v
template <typename T, int D>
TMPM_HD Vec<T, D> matvec_t(const Mat<T, D>& m, const Vec<T, D>& v) {
  Vec<T, D> r;
  for (int i = 0; i < D; ++i) {
    T s = T(0);
    for (int k = 0; k < D; ++k) s += m(k, i) * v[k];
    r[i] = s;
  }
  return r;
}

template <typename T>
TMPM_HD T determinant(const Mat<T, 2>& m) {
  return m(0, 0) * m(1, 1) - m(0, 1) * m(1, 0);
}

template <typename T>
TMPM_HD T determinant(const Mat<T, 3>& m) {
  return m(0, 0) * (m(1, 1) * m(2, 2) - m(1, 2) * m(2, 1)) -
         m(0, 1) * (m(1, 0) * m(2, 2) - m(1, 2) * m(2, 0)) +
         m(0, 2) * (m(1, 0) * m(2, 1) - m(1, 1) * m(2, 0));
}

// Cofactor matrix cof(F) = det(F) F^{-T}, polynomial in F so it stays defined
// (and differentiable) when F is singular.
template <typename T>
TMPM_HD Mat<T, 2> cofactor(const Mat<T, 2>& m) {
  Mat<T, 2> r;
  r(0, 0) = m(1, 1);
  r(0, 1) = -m(1, 0);
  r(1, 0) = -m(0, 1);
  r(1, 1) = m(0, 0);
  return r;
}

template <typename T>
TMPM_HD Mat<T, 3> cofactor(const Mat<T, 3>& m) {
  Mat<T, 3> r;
  for (int i = 0; i < 3; ++i) {
    const int i1 = (i + 1) % 3, i2 = (i + 2) % 3;
    for (int j = 0; j < 3; ++j) {
      const int j1 = (j + 1) % 3, j2 = (j + 2) % 3;
      r(i, j) = m(i1, j1) * m(i2, j2) - m(i1, j2) * m(i2, j1);
    }
  }
  return r;
}

// Vector-Jacobian product of cofactor: returns sum_ij g_ij d cof(F)_ij / dF.
template <typename T>
TMPM_HD Mat<T, 2> cofactor_vjp(const Mat<T, 2>& /*m*/, const Mat<T, 2>& g) {
  Mat<T, 2> r;
  r(1, 1) = g(0, 0);
  r(1, 0) = -g(0, 1);
  r(0, 1) = -g(1, 0);
  r(0, 0) = g(1, 1);
  return r;
}

template <typename T>
TMPM_HD Mat<T, 3> cofactor_vjp(const Mat<T, 3>& m, const Mat<T, 3>& g) {
  Mat<T, 3> r = Mat<T, 3>::zero();
  for (int i = 0; i < 3; ++i) {
    const int i1 = (i + 1) % 3, i2 = (i + 2) % 3;
    for (int j = 0; j < 3; ++j) {
      const int j1 = (j + 1) % 3, j2 = (j + 2) % 3;
      const T gij = g(i, j);
      r(i1, j1) += gij * m(i2, j2);
      r(i2, j2) += gij * m(i1, j1);
      r(i1, j2) -= gij * m(i2, j1);
      r(i2, j1) -= gij * m(i1, j2);
    }
  }
  return r;
}

// F^{-T} through the cofactor; the caller guarantees det F != 0.
template <typename T, int D>
TMPM_HD Mat<T, D> inverse_transpose(const Mat<T, D>& m) {
  const T inv_det = T(1) / determinant(m);
  return inv_det * cofactor(m);
}

}  // namespace torchmpm
