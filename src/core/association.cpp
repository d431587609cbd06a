// The kd-tree matcher and one association at a pose (associate.hpp), as
// registration.correspondences.associate.associate does it, plus their Python bindings:
// _core.KdTree (a _core.Matcher) and the test hook _core.associate.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <numeric>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/tuple.h>

#include "associate.hpp"
#include "kdtree.hpp"
#include "matcher.hpp"
#include "numpy.hpp"

namespace nb = nanobind;

namespace regcore {

namespace {

// Mutual (reciprocal) check (registration/correspondences/mutual.py; Pulli 1999): keep i -> j only
// when the nearest transformed source point of target j is i. Ties in that back search go to the
// smallest source index (cKDTree, which the Python code uses, leaves them undefined).
template <int D>
void mutual_check(const std::vector<double>& src_t, std::size_t n, const double* tgt_points,
                  const std::vector<std::int64_t>& idx, std::vector<char>& valid, int threads) {
  std::vector<std::int64_t> cand;
  for (std::size_t i = 0; i < n; ++i)
    if (valid[i]) cand.push_back(static_cast<std::int64_t>(i));
  if (cand.empty()) return;
  std::vector<double> q(cand.size() * D);
  for (std::size_t c = 0; c < cand.size(); ++c)
    for (int a = 0; a < D; ++a) q[c * D + a] = tgt_points[static_cast<std::size_t>(idx[cand[c]]) * D + a];
  const KdTree<D> back_tree(src_t.data(), n, threads);
  std::vector<std::int64_t> back(cand.size());
  std::vector<double> d2(cand.size());
  back_tree.knn(q.data(), cand.size(), 1, back.data(), d2.data(), threads);
  for (std::size_t c = 0; c < cand.size(); ++c)
    if (back[c] != cand[c]) valid[static_cast<std::size_t>(cand[c])] = 0;
}

// Trimmed ICP (Chetverikov et al., ICPR 2002), as weighting/trimming.py's trim with min_keep 3:
// of K > 3 gated pairs keep the k = max(3, floor(ratio K + 1e-9)) with the smallest distance,
// in increasing source order. Equal distances at the cut go to the smaller source index
// (numpy's argpartition leaves them undefined).
// weighting/trimming.py's auto_ratio, in the same operations (the same bits): over an even stride of
// at most kAutoSample of the gated pairs (np.linspace(0, K - 1, S).astype(int64)), the squared
// distances sorted, f = k / S and obj = sqrt(cumsum / k) / f^5; the largest f in [kAutoMin, 1]
// where obj is smallest (Phillips, Liu & Tomasi, 3DIM 2007).
constexpr double kAutoMin = 0.25;
constexpr std::size_t kAutoSample = 4096;

double auto_ratio(const std::vector<std::int64_t>& sel, const std::vector<double>& dist) {
  const std::size_t K = sel.size();
  if (K < 10) return 1.0;
  const std::size_t S = std::min(K, kAutoSample);
  std::vector<double> d2(S);
  if (K <= kAutoSample) {
    for (std::size_t i = 0; i < S; ++i) {
      const double d = dist[static_cast<std::size_t>(sel[i])];
      d2[i] = d * d;
    }
  } else {
    const double step = static_cast<double>(K - 1) / static_cast<double>(S - 1);
    for (std::size_t i = 0; i < S; ++i) {
      const std::size_t j = i + 1 == S ? K - 1 : static_cast<std::size_t>(static_cast<double>(i) * step);
      const double d = dist[static_cast<std::size_t>(sel[j])];
      d2[i] = d * d;
    }
  }
  std::sort(d2.begin(), d2.end());
  const std::size_t lo = static_cast<std::size_t>(std::max(std::ceil(kAutoMin * static_cast<double>(S)) - 1.0, 0.0));
  double cum = 0.0, best = std::numeric_limits<double>::infinity();
  std::size_t best_k = S;
  for (std::size_t i = 0; i < S; ++i) {
    cum += d2[i];
    if (i < lo) continue;
    const double k = static_cast<double>(i + 1), f = k / static_cast<double>(S);
    const double obj = std::sqrt(cum / k) / (f * f * f * f * f);
    if (obj <= best) {
      best = obj;
      best_k = i + 1;
    }
  }
  return static_cast<double>(best_k) / static_cast<double>(S);
}

void trim(std::vector<std::int64_t>& sel, const std::vector<double>& dist, double ratio) {
  const std::size_t K = sel.size();
  constexpr std::size_t min_keep = 3;
  if (ratio < 0.0) ratio = auto_ratio(sel, dist);
  if (ratio >= 1.0 || K <= min_keep) return;
  const double kf = std::floor(ratio * static_cast<double>(K) + 1e-9);  // 0.29 * 100 is 28.999...
  const std::size_t k = std::max(min_keep, kf > 0.0 ? static_cast<std::size_t>(kf) : std::size_t{0});
  if (k >= K) return;
  // the k-th smallest (distance, index) is the cut; the pairs up to it are then taken in one pass
  // over sel, which is in increasing source order already (no sort of the kept pairs)
  const auto before = [&](std::int64_t a, std::int64_t b) {
    const double da = dist[static_cast<std::size_t>(a)], db = dist[static_cast<std::size_t>(b)];
    return da < db || (da == db && a < b);
  };
  std::vector<std::int64_t> part(sel);
  std::nth_element(part.begin(), part.begin() + static_cast<std::ptrdiff_t>(k - 1), part.end(), before);
  const std::int64_t cut = part[k - 1];
  std::size_t kept = 0;
  for (std::size_t i = 0; i < K; ++i)
    if (!before(cut, sel[i])) sel[kept++] = sel[i];
  sel.resize(kept);
}

}  // namespace

void associate(const Matcher& matcher, const double* src, const double* src_normals, std::size_t n, int d,
               const double* tgt_points, const double* tgt_normals, std::size_t m, const double* T,
               const AssociationOptions& opt, Association& out, bool warm) {
  (void)m;  // the target size: the matcher's (tgt_points / tgt_normals have m rows)
  if (d != matcher.dim()) throw std::invalid_argument("associate: the source and the matcher differ in dimension");
  if (!std::isnan(opt.normal_gate_min) && (src_normals == nullptr || tgt_normals == nullptr))
    throw std::invalid_argument("associate: the normal gate needs source and target normals");
  if (opt.mutual && tgt_points == nullptr) throw std::invalid_argument("associate: the mutual check needs tgt_points");
  const std::size_t dd = static_cast<std::size_t>(d);
  const std::size_t w = dd + 1;  // row stride of T
  // src_t = R p + t, each coordinate summed in axis order (numpy: src @ R.T + t)
  out.src_t.resize(n * dd);
  for (std::size_t i = 0; i < n; ++i) {
    const double* p = src + i * dd;
    for (std::size_t r = 0; r < dd; ++r) {
      double s = T[r * w] * p[0];
      for (std::size_t c = 1; c < dd; ++c) s += T[r * w + c] * p[c];
      out.src_t[i * dd + r] = s + T[r * w + dd];
    }
  }
  const bool hint = warm && out.idx.size() == n;
  std::vector<std::int64_t> prev;
  if (hint) prev.swap(out.idx);
  out.dist.resize(n);
  out.idx.resize(n);
  matcher.match(out.src_t.data(), n, opt.max_distance, out.dist.data(), out.idx.data(),
                hint ? prev.data() : nullptr, opt.threads);

  std::vector<char> valid(n);
  for (std::size_t i = 0; i < n; ++i) valid[i] = out.idx[i] >= 0;
  // normal gate |(R n_s) . n_t| >= cos(theta_max) (Pulli 1999; weighting/gates.py normal_gate)
  if (!std::isnan(opt.normal_gate_min)) {
    for (std::size_t i = 0; i < n; ++i) {
      if (!valid[i]) continue;
      const double* ns = src_normals + i * dd;
      const double* nt = tgt_normals + static_cast<std::size_t>(out.idx[i]) * dd;
      double dot = 0.0;
      for (std::size_t r = 0; r < dd; ++r) {
        double s = T[r * w] * ns[0];
        for (std::size_t c = 1; c < dd; ++c) s += T[r * w + c] * ns[c];
        dot = r == 0 ? s * nt[0] : dot + s * nt[r];
      }
      valid[i] = std::abs(dot) >= opt.normal_gate_min;
    }
  }
  if (opt.mutual) {
    if (d == 2)
      mutual_check<2>(out.src_t, n, tgt_points, out.idx, valid, opt.threads);
    else
      mutual_check<3>(out.src_t, n, tgt_points, out.idx, valid, opt.threads);
  }
  out.sel.clear();
  for (std::size_t i = 0; i < n; ++i)
    if (valid[i]) out.sel.push_back(static_cast<std::int64_t>(i));
  trim(out.sel, out.dist, opt.trim_ratio);
  out.tidx.resize(out.sel.size());
  for (std::size_t k = 0; k < out.sel.size(); ++k) out.tidx[k] = out.idx[static_cast<std::size_t>(out.sel[k])];
}

}  // namespace regcore

// ---------------------------------------------------------------------------------------------
// Python bindings

namespace {

using CArray = nb::ndarray<const double, nb::c_contig, nb::device::cpu>;
using CIndex = nb::ndarray<const std::int64_t, nb::c_contig, nb::device::cpu>;
using regcore::to_numpy;

// The row count of a (rows, d) array, or ValueError naming the argument.
std::size_t rows_of(const CArray& a, const char* name, int d) {
  if (a.ndim() != 2 || (d > 0 && a.shape(1) != static_cast<std::size_t>(d)) || (d <= 0 && a.shape(1) != 2 &&
                                                                               a.shape(1) != 3)) {
    std::string want = d > 0 ? "(n, " + std::to_string(d) + ")" : "(n, 2) or (n, 3)";
    std::string got = "(";
    for (std::size_t i = 0; i < a.ndim(); ++i) got += (i ? ", " : "") + std::to_string(a.shape(i));
    throw nb::value_error((std::string(name) + " must be a " + want + " float64 array, got shape " + got + ")").c_str());
  }
  return a.shape(0);
}

using regcore::AnyKdTree;

nb::tuple tree_match(const AnyKdTree& tree, const CArray& query, std::optional<double> max_distance,
                     std::optional<CIndex> prev, int threads) {
  const std::size_t n = rows_of(query, "query", tree.dim());
  const double gate = max_distance ? *max_distance : std::numeric_limits<double>::infinity();
  if (prev && (prev->ndim() != 1 || prev->shape(0) != n))
    throw nb::value_error("prev must be an (n,) int64 array, one entry per query point");
  std::vector<double> dist(n);
  std::vector<std::int64_t> idx(n);
  {
    nb::gil_scoped_release release;
    tree.match(query.data(), n, gate, dist.data(), idx.data(), prev ? prev->data() : nullptr, threads);
  }
  return nb::make_tuple(to_numpy(std::move(dist), {n}), to_numpy(std::move(idx), {n}));
}

nb::tuple tree_knn(const AnyKdTree& tree, const CArray& query, int k, int threads) {
  const std::size_t n = rows_of(query, "query", tree.dim());
  if (k < 1) throw nb::value_error("k must be >= 1");
  // clamped here, as kdtree.hpp's knn asks of its caller
  const std::size_t kk = std::min<std::size_t>(static_cast<std::size_t>(k), tree.size());
  std::vector<std::int64_t> idx(n * kk);
  std::vector<double> d2(n * kk);
  if (kk > 0) {
    nb::gil_scoped_release release;
    tree.knn(query.data(), n, static_cast<int>(kk), idx.data(), d2.data(), threads);
  }
  return nb::make_tuple(to_numpy(std::move(idx), {n, kk}), to_numpy(std::move(d2), {n, kk}));
}

nb::ndarray<nb::numpy, double> tree_spacing(const AnyKdTree& tree, const CArray& query, int threads) {
  const std::size_t n = rows_of(query, "query", tree.dim());
  std::vector<double> out(n, std::numeric_limits<double>::infinity());
  if (tree.size() >= 2) {
    nb::gil_scoped_release release;
    std::vector<std::int64_t> idx(n * 2);
    std::vector<double> d2(n * 2);
    tree.knn(query.data(), n, 2, idx.data(), d2.data(), threads);
    for (std::size_t i = 0; i < n; ++i) out[i] = std::sqrt(d2[2 * i + 1]);
  }
  return to_numpy(std::move(out), {n});
}

nb::tuple py_associate(const regcore::Matcher& matcher, const CArray& src, std::optional<CArray> src_normals,
                       const CArray& tgt_points, std::optional<CArray> tgt_normals, const CArray& T,
                       std::optional<double> max_distance, std::optional<double> normal_gate_min, bool mutual,
                       double trim_ratio, int threads) {
  const int d = matcher.dim();
  const std::size_t n = rows_of(src, "src", d);
  const std::size_t m = rows_of(tgt_points, "tgt_points", d);
  if (m != matcher.size()) throw nb::value_error("tgt_points must be the matcher's target (same number of points)");
  if (T.ndim() != 2 || T.shape(0) != static_cast<std::size_t>(d + 1) || T.shape(1) != static_cast<std::size_t>(d + 1))
    throw nb::value_error(("T must be a (" + std::to_string(d + 1) + ", " + std::to_string(d + 1) + ") array").c_str());
  regcore::AssociationOptions opt;
  if (max_distance) opt.max_distance = *max_distance;
  if (normal_gate_min) {
    if (!src_normals || !tgt_normals) throw nb::value_error("the normal gate needs src_normals and tgt_normals");
    if (rows_of(*src_normals, "src_normals", d) != n) throw nb::value_error("src_normals must have one row per source point");
    if (rows_of(*tgt_normals, "tgt_normals", d) != m) throw nb::value_error("tgt_normals must have one row per target point");
    opt.normal_gate_min = *normal_gate_min;
  }
  opt.mutual = mutual;
  opt.trim_ratio = trim_ratio;
  opt.threads = threads;
  regcore::Association out;
  {
    nb::gil_scoped_release release;
    regcore::associate(matcher, src.data(), normal_gate_min ? src_normals->data() : nullptr, n, d, tgt_points.data(),
                       normal_gate_min ? tgt_normals->data() : nullptr, m, T.data(), opt, out, false);
  }
  const std::size_t k = out.sel.size();
  return nb::make_tuple(to_numpy(std::move(out.src_t), {n, static_cast<std::size_t>(d)}),
                        to_numpy(std::move(out.sel), {k}), to_numpy(std::move(out.tidx), {k}));
}

}  // namespace

void bind_association(nb::module_& m) {
  nb::class_<AnyKdTree, regcore::Matcher>(
      m, "KdTree",
      "Exact Euclidean nearest neighbours in 2D or 3D target points (target frame). Ties (equal squared "
      "distances) go to the smallest target index.")
      .def(
          "__init__",
          [](AnyKdTree* self, const CArray& points, int threads) {
            const std::size_t n = rows_of(points, "points", 0);
            const int d = static_cast<int>(points.shape(1));
            nb::gil_scoped_release release;
            new (self) AnyKdTree(points.data(), n, d, threads);
          },
          nb::arg("points"), nb::arg("threads") = 0,
          "points: (n, d) float64, d = 2 or 3 (copied). threads: build threads and the default for queries "
          "(<= 0: one thread below 2000 query points, else all).")
      .def_prop_ro("threads", &AnyKdTree::threads)
      .def("match", &tree_match, nb::arg("query"), nb::arg("max_distance").none(), nb::arg("prev").none() = nb::none(),
           nb::arg("threads") = 0,
           "(dist (N,), idx (N,) int64): the nearest target point of each query point within max_distance "
           "(None: no gate), inf / -1 where none. prev: (N,) previous matches (-1: none), a warm start that "
           "does not change the answer.")
      .def("knn", &tree_knn, nb::arg("query"), nb::arg("k"), nb::arg("threads") = 0,
           "(idx (N, k) int64, d2 (N, k)): the k nearest target points, by squared distance ascending "
           "(ties: smaller index first); k is clamped to len(self).")
      .def("neighbour_spacing", &tree_spacing, nb::arg("query"), nb::arg("threads") = 0,
           "(N,) distance of each query point to its 2nd nearest target point (for target points: the "
           "nearest other one); inf with fewer than 2 target points.");

  m.def("associate", &py_associate, nb::arg("matcher"), nb::arg("src"), nb::arg("src_normals").none(),
        nb::arg("tgt_points"), nb::arg("tgt_normals").none(), nb::arg("T"), nb::arg("max_distance").none(),
        nb::arg("normal_gate_min").none(), nb::arg("mutual"), nb::arg("trim_ratio"), nb::arg("threads") = 0,
        "Test hook of regcore::associate: (src_t (N, d), sel (K,) int64, tidx (K,) int64) exactly as "
        "registration.correspondences.associate.associate at pose T ((d+1, d+1)). normal_gate_min: "
        "cos(theta_max) - 1e-12, as weighting.gates.normal_gate compares (None: no gate).");
}
