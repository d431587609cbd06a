// The preparation of one pyramid level, as registration/preprocess.py does it with Open3D and numpy:
// voxel centroids (Open3D's PointCloud::VoxelDownSample), their Morton order (spatial_order),
// normals from k nearest neighbours (Open3D's EstimateNormals with KDTreeSearchParamKNN), and the
// PCA normals + linearity of pca_normals / gicp_covariances. Bindings: _core.voxel_downsample,
// _core.spatial_order, _core.normals, _core.pca_normals and _core.prepare (a whole level in one call).
//
// Equality with the Python path, and why it holds:
// * centroids are bit-identical to Open3D's: the same grid origin (the points' minimum bound minus
//   half a voxel), the same index floor((p - origin) / voxel), each voxel's points summed in input
//   order and divided by their count. Threads partition the voxels (by a hash of their index), not
//   the points, so every sum keeps that order whatever the thread count;
// * the order is a total order, (Morton key, x, y, z, input index), which spatial_order computes too;
// * normals follow Open3D's method: the covariance from raw moments over the k nearest neighbours
//   (in their distance order), and Eberly's closed-form 3x3 eigensolver. Open3D's sign comes out too.
//   Measured (tests/test_core_prepare.py): every normal of the voxelised LiDAR pair has Open3D's
//   bits; on raw clouds the only differences beyond 1e-12 rad are points whose k-th neighbour ties
//   in distance with the next (kdtree.hpp keeps the smaller index, nanoflann its visiting order);
// * pca_normals uses Jacobi's method on the mean-centred covariance instead: within ~1e-12 of
//   numpy's eigh (Eberly's closed form would lose half the digits near repeated eigenvalues).
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <optional>
#include <stdexcept>
#include <string>
#include <tuple>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/tuple.h>

#ifdef _OPENMP
#include <omp.h>
#endif

#include "jacobi3.hpp"
#include "kdtree.hpp"
#include "numpy.hpp"

namespace nb = nanobind;

namespace regcore {
namespace prep {

// The default thread count (threads <= 0) is one below these sizes. One point costs ~20 ns in the
// voxel pass and ~0.8 us in a normal (k = 7, one thread); a parallel region costs ~10-50 us on an
// idle machine, but on this shared 2-core one, with libgomp's default active waiting, measured
// medians of 5-15 ms (a spinning thread starves the working one): the LiDAR level at 0.25 m
// (65k points -> 6k voxels) took 52 ms on two threads against 13 ms on one, and still 14 ms on
// two with OMP_WAIT_POLICY=passive. So the default stays on one thread where a level's work is a
// few milliseconds and goes parallel only where that is amortised (raw clouds).
constexpr std::size_t kVoxelParallelFrom = 250000;
constexpr std::size_t kNormalsParallelFrom = 20000;
// Queries per block of the normals: the block's neighbour lists stay in cache between the
// k-nearest search and the covariances.
constexpr std::size_t kBlock = 256;

inline int max_threads() {
#ifdef _OPENMP
  return omp_get_max_threads();
#else
  return 1;
#endif
}

// threads > 0: that many; else all cores from `from` items on, one below.
inline int resolve_threads(int threads, std::size_t n, std::size_t from) {
#ifdef _OPENMP
  const int t = threads > 0 ? threads : (n >= from ? max_threads() : 1);
  return std::max(1, t);
#else
  (void)threads, (void)n, (void)from;
  return 1;
#endif
}

// MurmurHash3's 64-bit finaliser (Appleby, 2011): every input bit affects every output bit, so both
// the high bits (the partition) and the low bits (the table slot) of packed voxel indices are mixed.
inline std::uint64_t mix64(std::uint64_t h) {
  h ^= h >> 33;
  h *= 0xff51afd7ed558ccdULL;
  h ^= h >> 33;
  h *= 0xc4ceb9fe1a85ec53ULL;
  h ^= h >> 33;
  return h;
}

inline int bit_width(std::uint64_t v) {
  int b = 0;
  while (v) {
    ++b;
    v >>= 1;
  }
  return b;
}

// ---------------------------------------------------------------------------------------------
// Voxel centroids

template <int D>
struct VoxelSum {
  double s[D];
  std::int64_t count;
};

// Open-addressing table (linear probing) from a packed voxel index to its slot in `sums`; the key
// ~0 marks an empty entry (packed indices use at most 63 bits). It starts small and doubles at a
// load of 1/2: sized for the points instead (up to ten times the voxels at 0.25 m on a LiDAR scan)
// it would outgrow the L2 cache, and every point would miss it.
template <int D>
struct VoxelTable {
  std::vector<std::uint64_t> keys;
  std::vector<std::uint32_t> slot;
  std::vector<VoxelSum<D>> sums;  // in first-seen order
  std::uint64_t mask = 0;

  explicit VoxelTable(std::size_t expected) { resize(std::max<std::size_t>(64, 2 * expected)); }

  void resize(std::size_t want) {
    std::size_t cap = 64;
    while (cap < want) cap <<= 1;
    std::vector<std::uint64_t> old_keys(cap, ~std::uint64_t{0});
    std::vector<std::uint32_t> old_slot(cap);
    old_keys.swap(keys);
    old_slot.swap(slot);
    mask = cap - 1;
    for (std::size_t e = 0; e < old_keys.size(); ++e)
      if (old_keys[e] != ~std::uint64_t{0}) {
        std::uint64_t f = mix64(old_keys[e]) & mask;
        while (keys[f] != ~std::uint64_t{0}) f = (f + 1) & mask;
        keys[f] = old_keys[e];
        slot[f] = old_slot[e];
      }
  }

  // The voxel of the last point added: consecutive points of a scan mostly share one (a ring's
  // points are centimetres apart), and then need neither the hash nor the probe.
  std::uint64_t last_key = ~std::uint64_t{0};
  std::uint32_t last_slot = 0;

  // Adds point p to the voxel `key`: the sum grows in the order points are added.
  void add(std::uint64_t key, const double* p) {
    if (key != last_key) {
      last_slot = find_or_insert(key, mix64(key));
      last_key = key;
    }
    VoxelSum<D>& v = sums[last_slot];
    for (int a = 0; a < D; ++a) v.s[a] += p[a];
    ++v.count;
  }

  std::uint32_t find_or_insert(std::uint64_t key, std::uint64_t h) {
    std::uint64_t e = h & mask;
    while (keys[e] != key) {
      if (keys[e] == ~std::uint64_t{0}) {
        if (2 * (sums.size() + 1) > keys.size()) {
          resize(2 * keys.size());
          e = h & mask;
          continue;
        }
        keys[e] = key;
        slot[e] = static_cast<std::uint32_t>(sums.size());
        VoxelSum<D> z;
        for (int a = 0; a < D; ++a) z.s[a] = 0.0;
        z.count = 0;
        sums.push_back(z);
        break;
      }
      e = (e + 1) & mask;
    }
    return slot[e];
  }
};

// The centroid of each occupied voxel (n x D points in, m x D centroids out, in no defined order).
// Grid as Open3D's VoxelDownSample (the 2D points lifted to z = 0 there give the same x, y):
// origin = min bound - voxel / 2, index = int(floor((p - origin) / voxel)), which it refuses once
// the extent exceeds INT_MAX voxels. Returns false (nothing done) when the grid's packed index
// would need more than 63 bits (over ~2 million voxels along each axis): the caller falls back.
template <int D>
bool voxel_centroids(const double* p, std::size_t n, double voxel, int threads, std::vector<double>& out) {
  if (!(voxel > 0.0)) throw std::runtime_error("voxel_size <= 0.");
  out.clear();
  if (n == 0) return true;
  double mn[D], mx[D], origin[D];
  for (int a = 0; a < D; ++a) mn[a] = mx[a] = p[a];
  for (std::size_t i = 1; i < n; ++i)
    for (int a = 0; a < D; ++a) {
      mn[a] = std::min(mn[a], p[i * D + a]);
      mx[a] = std::max(mx[a], p[i * D + a]);
    }
  double widest = voxel;  // the lifted z axis of a 2D cloud spans one voxel
  for (int a = 0; a < D; ++a) {
    origin[a] = mn[a] - voxel * 0.5;
    widest = std::max(widest, (mx[a] + voxel * 0.5) - origin[a]);
  }
  if (voxel * std::numeric_limits<int>::max() < widest) throw std::runtime_error("voxel_size is too small.");
  // pack the per-axis indices (all >= 0: origin <= every point) into one key
  int shift[D];
  int bits = 0;
  for (int a = 0; a < D; ++a) {
    shift[a] = bits;
    bits += bit_width(static_cast<std::uint64_t>(static_cast<int>(std::floor((mx[a] - origin[a]) / voxel))));
  }
  if (bits > 63) return false;

  // Open3D's int(floor(x)) is int(x) here, x being >= 0 (a truncation, one instruction; the
  // floor of an x86-64 build without SSE4.1 costs some twenty)
  auto key_of = [&](const double* q) {
    std::uint64_t k = 0;
    for (int a = 0; a < D; ++a) {
      const int idx = static_cast<int>((q[a] - origin[a]) / voxel);
      k |= static_cast<std::uint64_t>(static_cast<std::uint32_t>(idx)) << shift[a];
    }
    return k;
  };
  auto centroids = [](const VoxelTable<D>& table, std::vector<double>& c) {
    c.resize(table.sums.size() * D);
    for (std::size_t v = 0; v < table.sums.size(); ++v)
      for (int a = 0; a < D; ++a) c[v * D + a] = table.sums[v].s[a] / static_cast<double>(table.sums[v].count);
  };
  const int t = std::min(resolve_threads(threads, n, kVoxelParallelFrom), 64);
  if (t == 1) {  // the first size of the table is a guess: it grows as needed
    VoxelTable<D> table(n / 16);
    for (std::size_t i = 0; i < n; ++i) {
      const std::uint64_t k = key_of(p + i * D);
      table.add(k, p + i * D);
    }
    centroids(table, out);
    return true;
  }
  std::vector<std::uint64_t> key(n);
  std::vector<std::uint8_t> part(n);
  std::vector<std::vector<double>> chunk(t);
  const std::int64_t nn = static_cast<std::int64_t>(n);
#pragma omp parallel num_threads(t)
  {
#pragma omp for schedule(static)
    for (std::int64_t i = 0; i < nn; ++i) {
      key[i] = key_of(p + i * D);
      part[i] = static_cast<std::uint8_t>(((mix64(key[i]) >> 32) * static_cast<std::uint64_t>(t)) >> 32);
    }
    // (after the loop's barrier) a thread owns the voxels of its partitions and adds their points
    // in input order; the runtime may give fewer threads than asked for (nested, limited)
#ifdef _OPENMP
    const int me = omp_get_thread_num(), team = omp_get_num_threads();
#else
    const int me = 0, team = 1;
#endif
    for (int q = me; q < t; q += team) {
      VoxelTable<D> table(n / (16 * static_cast<std::size_t>(t)));
      for (std::size_t i = 0; i < n; ++i)
        if (part[i] == q) table.add(key[i], p + i * D);
      centroids(table, chunk[q]);
    }
  }
  std::size_t total = 0;
  for (const auto& c : chunk) total += c.size();
  out.reserve(total);
  for (const auto& c : chunk) out.insert(out.end(), c.begin(), c.end());
  return true;
}

// ---------------------------------------------------------------------------------------------
// Morton order (preprocess.spatial_order)

// Spreads the low 21 (3D) / 32 (2D) bits of v so that D keys interleave: the same masks as
// preprocess._spread_bits.
template <int D>
inline std::uint64_t spread_bits(std::uint64_t v) {
  if (D == 3) {
    v &= 0x1FFFFFULL;
    v = (v | (v << 32)) & 0x1F00000000FFFFULL;
    v = (v | (v << 16)) & 0x1F0000FF0000FFULL;
    v = (v | (v << 8)) & 0x100F00F00F00F00FULL;
    v = (v | (v << 4)) & 0x10C30C30C30C30C3ULL;
    v = (v | (v << 2)) & 0x1249249249249249ULL;
  } else {
    v &= 0xFFFFFFFFULL;
    v = (v | (v << 16)) & 0x0000FFFF0000FFFFULL;
    v = (v | (v << 8)) & 0x00FF00FF00FF00FFULL;
    v = (v | (v << 4)) & 0x0F0F0F0F0F0F0F0FULL;
    v = (v | (v << 2)) & 0x3333333333333333ULL;
    v = (v | (v << 1)) & 0x5555555555555555ULL;
  }
  return v;
}

// The permutation putting the n x D points in Morton (Z-curve) order of cell-sized grid cells,
// ties (points in one cell) broken by (x, y, z) and then by input index: a total order, so the
// result does not depend on the sort algorithm, and preprocess.spatial_order gives the same one.
// The key is spatial_order's: cell = max(cell, extent / (2^bits - 1), 1e-12) with the extent the
// widest side of the bounding box, key bits of axis a = uint64((x_a - min_a) / cell).
template <int D>
void morton_order(const double* p, std::size_t n, double cell, std::vector<std::uint32_t>& order) {
  order.resize(n);
  for (std::size_t i = 0; i < n; ++i) order[i] = static_cast<std::uint32_t>(i);
  if (n < 2) return;
  double lo[D], hi[D];
  for (int a = 0; a < D; ++a) lo[a] = hi[a] = p[a];
  for (std::size_t i = 1; i < n; ++i)
    for (int a = 0; a < D; ++a) {
      lo[a] = std::min(lo[a], p[i * D + a]);
      hi[a] = std::max(hi[a], p[i * D + a]);
    }
  double extent = hi[0] - lo[0];
  for (int a = 1; a < D; ++a) extent = std::max(extent, hi[a] - lo[a]);
  const int bits = D == 3 ? 21 : 32;
  const double c = std::max({cell, extent / static_cast<double>((std::uint64_t{1} << bits) - 1), 1e-12});
  std::vector<std::uint64_t> key(n);
  std::uint64_t kmax = 0;
  for (std::size_t i = 0; i < n; ++i) {
    std::uint64_t k = 0;
    for (int a = 0; a < D; ++a)
      k |= spread_bits<D>(static_cast<std::uint64_t>((p[i * D + a] - lo[a]) / c)) << a;
    key[i] = k;
    kmax = std::max(kmax, k);
  }
  // LSD radix sort, 8 bits a pass over the bits in use: stable, so equal keys stay in index order
  std::vector<std::uint32_t> tmp(n);
  const int used = bit_width(kmax);
  for (int s = 0; s < used; s += 8) {
    std::size_t count[257] = {};
    for (std::size_t i = 0; i < n; ++i) ++count[((key[order[i]] >> s) & 0xFF) + 1];
    for (int b = 0; b < 256; ++b) count[b + 1] += count[b];
    for (std::size_t i = 0; i < n; ++i) tmp[count[(key[order[i]] >> s) & 0xFF]++] = order[i];
    order.swap(tmp);
  }
  // runs of equal keys (two centroids in one Morton cell): by coordinates, then index
  auto by_coords = [&](std::uint32_t x, std::uint32_t y) {
    for (int a = 0; a < D; ++a) {
      const double u = p[static_cast<std::size_t>(x) * D + a], v = p[static_cast<std::size_t>(y) * D + a];
      if (u < v) return true;
      if (v < u) return false;
    }
    return x < y;
  };
  for (std::size_t i = 0; i < n;) {
    std::size_t j = i + 1;
    while (j < n && key[order[j]] == key[order[i]]) ++j;
    if (j - i > 1) std::sort(order.begin() + i, order.begin() + j, by_coords);
    i = j;
  }
}

// ---------------------------------------------------------------------------------------------
// Eigenvectors: Eberly, "A Robust Eigensolver for 3 x 3 Symmetric Matrices" (Geometric Tools,
// 2014), which Open3D's EstimateNormals uses. The eigenvalues come in closed form from the
// trigonometric solution of the characteristic cubic of B = (A - qI) / p; the eigenvector of the
// eigenvalue farthest from the other two is the widest cross product of two rows of A - lambda I,
// the second one is solved for in the plane orthogonal to the first, the third is their cross
// product. The expressions are written in the paper's order, so the rounding is Open3D's.

using Eigen::Matrix3d;
using Eigen::Vector3d;

// The unit eigenvector of the eigenvalue `ev` of A, which has multiplicity 1 (Eberly, section 2.1).
inline Vector3d eigvec_isolated(const Matrix3d& A, double ev) {
  const Vector3d r0(A(0, 0) - ev, A(0, 1), A(0, 2));
  const Vector3d r1(A(0, 1), A(1, 1) - ev, A(1, 2));
  const Vector3d r2(A(0, 2), A(1, 2), A(2, 2) - ev);
  const Vector3d c01 = r0.cross(r1), c02 = r0.cross(r2), c12 = r1.cross(r2);
  const double d01 = c01.dot(c01), d02 = c02.dot(c02), d12 = c12.dot(c12);
  // the widest cross product is the most accurate direction (the first of equal ones, as Open3D)
  int widest = 0;
  double dmax = d01;
  if (d02 > dmax) widest = 1, dmax = d02;
  if (d12 > dmax) widest = 2;
  if (widest == 0) return c01 / std::sqrt(d01);
  if (widest == 1) return c02 / std::sqrt(d02);
  return c12 / std::sqrt(d12);
}

// (big, small) scaled to unit length, for |big| >= |small|, big != 0: the ratio first, then
// 1 / sqrt(1 + t^2), in Eberly's order (which Open3D follows: the normals must be its bits).
inline void unit_pair(double& big, double& small) {
  small /= big;
  big = 1 / std::sqrt(1 + small * small);
  small *= big;
}

// The unit eigenvector of the eigenvalue `ev` of A orthogonal to the eigenvector e (Eberly,
// section 2.2): with (U, V) an orthonormal basis of e's orthogonal plane, the 2x2 problem
// [U V]^T (A - ev I) [U V] x = 0, solved from its row of larger norm.
inline Vector3d eigvec_orthogonal(const Matrix3d& A, const Vector3d& e, double ev) {
  Vector3d U, V;
  if (std::abs(e(0)) > std::abs(e(1))) {
    const double inv = 1 / std::sqrt(e(0) * e(0) + e(2) * e(2));
    U << -e(2) * inv, 0, e(0) * inv;
  } else {
    const double inv = 1 / std::sqrt(e(1) * e(1) + e(2) * e(2));
    U << 0, e(2) * inv, -e(1) * inv;
  }
  V = e.cross(U);
  const Vector3d AU(A(0, 0) * U(0) + A(0, 1) * U(1) + A(0, 2) * U(2),
                    A(0, 1) * U(0) + A(1, 1) * U(1) + A(1, 2) * U(2),
                    A(0, 2) * U(0) + A(1, 2) * U(1) + A(2, 2) * U(2));
  const Vector3d AV(A(0, 0) * V(0) + A(0, 1) * V(1) + A(0, 2) * V(2),
                    A(0, 1) * V(0) + A(1, 1) * V(1) + A(1, 2) * V(2),
                    A(0, 2) * V(0) + A(1, 2) * V(1) + A(2, 2) * V(2));
  double m00 = U(0) * AU(0) + U(1) * AU(1) + U(2) * AU(2) - ev;
  double m01 = U(0) * AV(0) + U(1) * AV(1) + U(2) * AV(2);
  double m11 = V(0) * AV(0) + V(1) * AV(1) + V(2) * AV(2) - ev;
  const double a00 = std::abs(m00), a01 = std::abs(m01), a11 = std::abs(m11);
  // normalise the row of larger magnitude; its orthogonal direction in (U, V) is the answer
  if (a00 >= a11) {
    if (std::max(a00, a01) <= 0) return U;  // the 2x2 block is zero: any direction
    if (a00 >= a01)
      unit_pair(m00, m01);
    else
      unit_pair(m01, m00);
    return m01 * U - m00 * V;
  }
  if (std::max(a11, a01) <= 0) return U;
  if (a11 >= a01)
    unit_pair(m11, m01);
  else
    unit_pair(m01, m11);
  return m11 * U - m01 * V;
}

// Eigenvalues (ascending, in `ev`) and the unit eigenvector of the smallest of a symmetric A.
// A zero matrix gives (0, 0, 0) and a zero vector (Open3D then uses (0, 0, 1)); a diagonal one the
// axis of its smallest entry, (0, 0, 1) when no entry is strictly smallest (as Open3D).
inline Vector3d smallest_eigvec(Matrix3d A, double ev[3]) {
  // Eberly scales by the largest |entry| to avoid overflow; Open3D by the largest entry, which is
  // the same for a covariance (its largest entry is on its diagonal) and gives Open3D's rounding
  const double scale = A.maxCoeff();
  if (scale == 0) {
    ev[0] = ev[1] = ev[2] = 0.0;
    return Vector3d::Zero();
  }
  A /= scale;
  const double off = A(0, 1) * A(0, 1) + A(0, 2) * A(0, 2) + A(1, 2) * A(1, 2);
  if (!(off > 0)) {
    double d[3] = {A(0, 0) * scale, A(1, 1) * scale, A(2, 2) * scale};
    ev[0] = d[0], ev[1] = d[1], ev[2] = d[2];
    std::sort(ev, ev + 3);
    if (A(0, 0) < A(1, 1) && A(0, 0) < A(2, 2)) return Vector3d(1, 0, 0);
    if (A(1, 1) < A(0, 0) && A(1, 1) < A(2, 2)) return Vector3d(0, 1, 0);
    return Vector3d(0, 0, 1);
  }
  const double q = (A(0, 0) + A(1, 1) + A(2, 2)) / 3;
  const double b00 = A(0, 0) - q, b11 = A(1, 1) - q, b22 = A(2, 2) - q;
  const double p = std::sqrt((b00 * b00 + b11 * b11 + b22 * b22 + off * 2) / 6);
  const double c00 = b11 * b22 - A(1, 2) * A(1, 2);
  const double c01 = A(0, 1) * b22 - A(1, 2) * A(0, 2);
  const double c02 = A(0, 1) * A(1, 2) - b11 * A(0, 2);
  const double det = (b00 * c00 - A(0, 1) * c01 + A(0, 2) * c02) / (p * p * p);
  // det(B) / 2 = cos(3 phi); B's eigenvalues are 2 cos(phi + 2 pi k / 3)
  const double half_det = std::min(std::max(det * 0.5, -1.0), 1.0);
  const double phi = std::acos(half_det) / static_cast<double>(3);
  const double two_thirds_pi = 2.09439510239319549;
  const double beta2 = std::cos(phi) * 2;
  const double beta0 = std::cos(phi + two_thirds_pi) * 2;
  const double beta1 = -(beta0 + beta2);
  const double e0 = q + p * beta0, e1 = q + p * beta1, e2 = q + p * beta2;
  ev[0] = e0 * scale, ev[1] = e1 * scale, ev[2] = e2 * scale;
  std::sort(ev, ev + 3);
  // start from the eigenvalue that is farther from the other two (well separated): the largest
  // when det(B) >= 0, else the smallest
  if (half_det >= 0) {
    const Vector3d v2 = eigvec_isolated(A, e2);
    if (e2 < e0 && e2 < e1) return v2;
    const Vector3d v1 = eigvec_orthogonal(A, v2, e1);
    if (e1 < e0 && e1 < e2) return v1;
    return v1.cross(v2);
  }
  const Vector3d v0 = eigvec_isolated(A, e0);
  if (e0 < e1 && e0 < e2) return v0;
  const Vector3d v1 = eigvec_orthogonal(A, v0, e1);
  if (e1 < e0 && e1 < e2) return v1;
  return v0.cross(v1);
}

// ---------------------------------------------------------------------------------------------
// Normals of k nearest neighbours

// Runs body(begin, end, idx) over blocks of kBlock points, with the k nearest neighbours of
// the block's points (kNN sorted by (d2, index), the point itself first) in idx / d2.
template <int D, class Body>
void for_neighbourhoods(const double* p, std::size_t n, int k, int threads, const Body& body) {
  const KdTree<D> tree(p, n, threads);
  const int t = resolve_threads(threads, n, kNormalsParallelFrom);
  const std::int64_t blocks = static_cast<std::int64_t>((n + kBlock - 1) / kBlock);
#pragma omp parallel num_threads(t) if (t > 1)
  {
    std::vector<std::int64_t> idx(kBlock * k);
    std::vector<double> d2(kBlock * k);
#pragma omp for schedule(dynamic, 1)
    for (std::int64_t b = 0; b < blocks; ++b) {
      const std::size_t begin = static_cast<std::size_t>(b) * kBlock;
      const std::size_t end = std::min(n, begin + kBlock);
      tree.knn(p + begin * D, end - begin, k, idx.data(), d2.data(), 1);
      body(begin, end, idx.data());
    }
  }
}

// Open3D's EstimateNormals(KDTreeSearchParamKNN(k)) of n x 3 points into normals (n x 3): the
// covariance of the k nearest (fewer than 3: the identity) from raw moments, E[x x^T] - E[x] E[x]^T,
// summed in neighbour order as Open3D's ComputeCovariance does; the unit eigenvector of its
// smallest eigenvalue; (0, 0, 1) where that is zero (all neighbours at one point).
void o3d_normals(const double* p, std::size_t n, int k, int threads, double* normals) {
  const int kk = static_cast<int>(std::min<std::size_t>(static_cast<std::size_t>(std::max(k, 0)), n));
  if (kk < 3) {
    for (std::size_t i = 0; i < n; ++i) normals[i * 3] = 0, normals[i * 3 + 1] = 0, normals[i * 3 + 2] = 1;
    return;
  }
  for_neighbourhoods<3>(p, n, kk, threads, [&](std::size_t begin, std::size_t end, const std::int64_t* idx) {
    for (std::size_t i = begin; i < end; ++i) {
      const std::int64_t* nb = idx + (i - begin) * kk;
      double m[9] = {};
      for (int j = 0; j < kk; ++j) {
        const double* q = p + nb[j] * 3;
        m[0] += q[0], m[1] += q[1], m[2] += q[2];
        m[3] += q[0] * q[0], m[4] += q[0] * q[1], m[5] += q[0] * q[2];
        m[6] += q[1] * q[1], m[7] += q[1] * q[2], m[8] += q[2] * q[2];
      }
      for (double& v : m) v /= static_cast<double>(kk);
      Matrix3d C;
      C(0, 0) = m[3] - m[0] * m[0];
      C(1, 1) = m[6] - m[1] * m[1];
      C(2, 2) = m[8] - m[2] * m[2];
      C(0, 1) = C(1, 0) = m[4] - m[0] * m[1];
      C(0, 2) = C(2, 0) = m[5] - m[0] * m[2];
      C(1, 2) = C(2, 1) = m[7] - m[1] * m[2];
      double ev[3];
      Vector3d nrm = smallest_eigvec(C, ev);
      if (nrm.norm() == 0.0) nrm = Vector3d(0, 0, 1);
      for (int a = 0; a < 3; ++a) normals[i * 3 + a] = nrm(a);
    }
  });
}

// preprocess.pca_normals of n x D points (Hoppe et al., SIGGRAPH 1992): the covariance of the k
// nearest about their mean (two passes, as numpy computes it: no cancellation of raw moments far
// from the origin), its smallest eigenvalue's unit eigenvector (unoriented), and the linearity
// 1 - lambda_min / lambda_next clipped to [0, 1]. 2D: the 2x2 eigenproblem in closed form (the
// major axis at half the angle atan2(2 c01, c00 - c11)); 3D: Jacobi's method.
template <int D>
void pca_normals(const double* p, std::size_t n, int k, int threads, double* normals, double* linearity) {
  const int kk = static_cast<int>(std::min<std::size_t>(static_cast<std::size_t>(std::max(k, 1)), n));
  if (n == 0) return;
  for_neighbourhoods<D>(p, n, kk, threads, [&](std::size_t begin, std::size_t end, const std::int64_t* idx) {
    for (std::size_t i = begin; i < end; ++i) {
      const std::int64_t* nb = idx + (i - begin) * kk;
      double mean[D] = {};
      for (int j = 0; j < kk; ++j)
        for (int a = 0; a < D; ++a) mean[a] += p[nb[j] * D + a];
      for (int a = 0; a < D; ++a) mean[a] /= kk;
      double C[D][D] = {};
      for (int j = 0; j < kk; ++j) {
        double d[D];
        for (int a = 0; a < D; ++a) d[a] = p[nb[j] * D + a] - mean[a];
        for (int a = 0; a < D; ++a)
          for (int b = a; b < D; ++b) C[a][b] += d[a] * d[b];
      }
      double lam0, lam1;
      double* out = normals + i * D;
      if (D == 2) {
        const double a = C[0][0] / kk, b = C[0][1] / kk, c = C[1][1] / kk;
        const double half = 0.5 * (a - c), r = std::hypot(half, b), mid = 0.5 * (a + c);
        lam0 = mid - r;
        lam1 = mid + r;
        const double theta = 0.5 * std::atan2(b, half);
        out[0] = -std::sin(theta);
        out[1] = std::cos(theta);
      } else {
        Matrix3d M;
        for (int a = 0; a < 3; ++a)
          for (int b = a; b < 3; ++b) M(a, b) = M(b, a) = C[a][b] / kk;
        double ev[3];
        const Vector3d v = smallest_eigvec_jacobi(M, ev);  // a zero covariance: (1, 0, 0), as eigh
        lam0 = ev[0];
        lam1 = ev[1];
        for (int a = 0; a < 3; ++a) out[a] = v(a);
      }
      const double lin = 1.0 - lam0 / std::max(lam1, 1e-300);
      linearity[i] = std::min(std::max(lin, 0.0), 1.0);
    }
  });
}

}  // namespace prep
}  // namespace regcore

// ---------------------------------------------------------------------------------------------
// Python bindings

namespace {

using CArray = nb::ndarray<const double, nb::c_contig, nb::device::cpu>;
using NpArray = nb::ndarray<nb::numpy, double>;
using regcore::to_numpy;

// The dimension of an (n, 2) / (n, 3) array (only 3 when three_d), or ValueError.
int dim_of(const CArray& a, bool three_d = false) {
  const bool ok = a.ndim() == 2 && (a.shape(1) == 3 || (!three_d && a.shape(1) == 2));
  if (!ok) {
    std::string got = "(";
    for (std::size_t i = 0; i < a.ndim(); ++i) got += (i ? ", " : "") + std::to_string(a.shape(i));
    throw nb::value_error(("points must be an " + std::string(three_d ? "(n, 3)" : "(n, 2) or (n, 3)") +
                           " float64 array, got shape " + got + ")")
                              .c_str());
  }
  if (a.shape(0) > static_cast<std::size_t>(std::numeric_limits<std::uint32_t>::max() / 2))
    throw nb::value_error("points: too many points");
  return static_cast<int>(a.shape(1));
}

// Voxel centroids of points (n x d) in Morton order, or None when the grid is too fine to pack.
std::optional<std::vector<double>> downsample(const double* p, std::size_t n, int d, double voxel, int threads) {
  std::vector<double> c;
  const bool ok = d == 2 ? regcore::prep::voxel_centroids<2>(p, n, voxel, threads, c)
                         : regcore::prep::voxel_centroids<3>(p, n, voxel, threads, c);
  if (!ok) return std::nullopt;
  const std::size_t m = c.size() / d;
  std::vector<std::uint32_t> order;
  if (d == 2)
    regcore::prep::morton_order<2>(c.data(), m, voxel, order);
  else
    regcore::prep::morton_order<3>(c.data(), m, voxel, order);
  std::vector<double> out(c.size());
  for (std::size_t i = 0; i < m; ++i)
    for (int a = 0; a < d; ++a) out[i * d + a] = c[static_cast<std::size_t>(order[i]) * d + a];
  return out;
}

std::optional<NpArray> py_voxel_downsample(const CArray& points, double voxel, int threads) {
  const int d = dim_of(points);
  std::optional<std::vector<double>> out;
  {
    nb::gil_scoped_release release;
    out = downsample(points.data(), points.shape(0), d, voxel, threads);
  }
  if (!out) return std::nullopt;
  const std::size_t m = out->size() / d;
  return to_numpy(std::move(*out), {m, static_cast<std::size_t>(d)});
}

// preprocess.valid_mask in one pass, and what preprocess._refuse_overflow needs: the points
// registration uses (|p|^2 finite and > 0: not NaN/inf, not the sensor's "no return" at the
// origin; finite normals when given), and among the others the finite ones whose squares overflow
// (beyond 1e150 m: a unit or encoding error, refused in Python with their count and worst value).
std::tuple<nb::ndarray<nb::numpy, bool>, std::int64_t, double> py_valid_mask(const CArray& points,
                                                                           std::optional<CArray> normals) {
  const int d = dim_of(points);
  const std::size_t n = points.shape(0);
  const double* nrm = nullptr;
  if (normals) {
    if (normals->ndim() != 2 || normals->shape(0) != n || static_cast<int>(normals->shape(1)) != d)
      throw nb::value_error("normals must have the shape of points");
    nrm = normals->data();
  }
  auto* keep = new std::vector<std::uint8_t>(n);
  std::int64_t n_big = 0;
  double worst = 0.0;
  {
    nb::gil_scoped_release release;
    const double* p = points.data();
    for (std::size_t i = 0; i < n; ++i) {
      const double* q = p + i * d;
      double s2 = 0.0, amax = 0.0;
      bool finite = true;
      for (int a = 0; a < d; ++a) {
        s2 += q[a] * q[a];
        finite = finite && std::isfinite(q[a]);
        amax = std::max(amax, std::fabs(q[a]));
      }
      bool ok = std::isfinite(s2) && s2 > 0.0;
      if (ok && nrm)
        for (int a = 0; a < d; ++a) ok = ok && std::isfinite(nrm[i * d + a]);
      (*keep)[i] = ok;
      if (!ok && finite && amax > 1e150) {
        ++n_big;
        worst = std::max(worst, amax);
      }
    }
  }
  nb::capsule owner(keep, [](void* v) noexcept { delete static_cast<std::vector<std::uint8_t>*>(v); });
  const std::size_t shape[1] = {n};
  nb::ndarray<nb::numpy, bool> mask(reinterpret_cast<bool*>(keep->data()), 1, shape, owner);
  return {mask, n_big, worst};
}

nb::ndarray<nb::numpy, std::int64_t> py_spatial_order(const CArray& points, double cell) {
  const int d = dim_of(points);
  const std::size_t n = points.shape(0);
  std::vector<std::uint32_t> order;
  {
    nb::gil_scoped_release release;
    if (d == 2)
      regcore::prep::morton_order<2>(points.data(), n, cell, order);
    else
      regcore::prep::morton_order<3>(points.data(), n, cell, order);
  }
  return to_numpy(std::vector<std::int64_t>(order.begin(), order.end()), {n});
}

NpArray py_normals(const CArray& points, int k, int threads) {
  dim_of(points, true);
  const std::size_t n = points.shape(0);
  std::vector<double> normals(n * 3);
  {
    nb::gil_scoped_release release;
    regcore::prep::o3d_normals(points.data(), n, k, threads, normals.data());
  }
  return to_numpy(std::move(normals), {n, 3});
}

nb::tuple py_pca_normals(const CArray& points, int k, int threads) {
  const int d = dim_of(points);
  const std::size_t n = points.shape(0);
  std::vector<double> normals(n * d), lin(n);
  {
    nb::gil_scoped_release release;
    if (d == 2)
      regcore::prep::pca_normals<2>(points.data(), n, k, threads, normals.data(), lin.data());
    else
      regcore::prep::pca_normals<3>(points.data(), n, k, threads, normals.data(), lin.data());
  }
  return nb::make_tuple(to_numpy(std::move(normals), {n, static_cast<std::size_t>(d)}), to_numpy(std::move(lin), {n}));
}

// One pyramid level of a 3D cloud: voxel centroids in Morton order (voxel None: the points as
// given), then Open3D's normals of k neighbours when asked.
nb::tuple py_prepare(const CArray& points, std::optional<double> voxel, int k, bool normals, int threads) {
  const int d = dim_of(points, normals);
  const std::size_t n = points.shape(0);
  std::optional<std::vector<double>> pts;
  std::vector<double> nrm;
  bool packed = true;
  {
    nb::gil_scoped_release release;
    const double* p = points.data();
    std::size_t m = n;
    if (voxel) {
      pts = downsample(p, n, d, *voxel, threads);
      packed = pts.has_value();
      if (packed) {
        p = pts->data();
        m = pts->size() / d;
      }
    }
    if (packed && normals) {
      nrm.resize(m * 3);
      regcore::prep::o3d_normals(p, m, k, threads, nrm.data());
    }
  }
  if (!packed) throw std::overflow_error("voxel grid too fine to index in 63 bits");
  nb::object out_pts = pts ? nb::cast(to_numpy(std::move(*pts), {pts->size() / d, static_cast<std::size_t>(d)}))
                           : nb::cast(points);
  nb::object out_nrm = normals ? nb::cast(to_numpy(std::move(nrm), {nrm.size() / 3, 3})) : nb::none();
  return nb::make_tuple(out_pts, out_nrm);
}

}  // namespace

void bind_prepare(nb::module_& m) {
  m.def("valid_mask", &py_valid_mask, nb::arg("points"), nb::arg("normals").none() = nb::none(),
        "preprocess.valid_mask of points (n, d) (and normals): (keep (n,) bool, the number of finite invalid "
        "points beyond 1e150, the largest |coordinate| among them).");
  m.def("voxel_downsample", &py_voxel_downsample, nb::arg("points"), nb::arg("voxel"), nb::arg("threads") = 0,
        "Centroids of the points (n, d) in each voxel, bit-identical to Open3D's voxel_down_sample, in "
        "spatial_order(centroids, voxel) order, (m, d); None when the grid needs more than 63 bits to index. "
        "threads <= 0: all cores from 250,000 points on.");
  m.def("spatial_order", &py_spatial_order, nb::arg("points"), nb::arg("cell"),
        "The permutation (n,) int64 of preprocess.spatial_order: Morton order of cell-sized cells, ties by "
        "(x, y, z), then index.");
  m.def("normals", &py_normals, nb::arg("points"), nb::arg("k"), nb::arg("threads") = 0,
        "Open3D's estimate_normals(KDTreeSearchParamKNN(k)) of the points (n, 3): unit normals (n, 3), "
        "Open3D's sign. threads <= 0: all cores from 20,000 points on.");
  m.def("pca_normals", &py_pca_normals, nb::arg("points"), nb::arg("k"), nb::arg("threads") = 0,
        "preprocess.pca_normals of the points (n, d): (normals (n, d), linearity (n,)); unoriented.");
  m.def("prepare", &py_prepare, nb::arg("points"), nb::arg("voxel").none(), nb::arg("k"), nb::arg("normals"),
        nb::arg("threads") = 0,
        "One pyramid level: (points, normals or None): voxel_downsample (voxel None: the points as given), "
        "then normals(points, k) when normals is true (3D only). OverflowError: grid too fine to index.");
}
