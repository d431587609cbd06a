// An exact Euclidean kd-tree (Friedman, Bentley & Finkel, "An algorithm for finding best matches in
// logarithmic expected time", ACM TOMS 1977) over 2D or 3D target points: the kd-tree matcher of the
// loop (nearest neighbour within a gate) and the k-nearest search of the preparation (normals).
//
// Build: median split along the widest extent (balanced, depth ~log2(n / 8)), nodes in preorder.
// Search (match): bottom up from a leaf, the warm start's (the previous match's leaf, its distance
// as the first bound) or else the query's own: scan it, then climb while the query ball may leave
// the node's cell, searching each sibling subtree top down, and stop as soon as the ball lies
// inside the cell (Friedman, Bentley & Finkel's ball-within-bounds test, started from a leaf as in
// Bentley's bottom-up search, "K-d trees for semidynamic point sets", SoCG 1990). The top-
// down parts use the incremental cell distance of Arya & Mount ("Algorithms for fast vector
// quantization", DCC 1993): every node keeps the extent of its two children along its split axis,
// so the bound of the far child replaces one axis term of the running squared distance.
//
// Results are defined independently of the tree shape, the warm start and the thread count:
// the nearest point is the one with the smallest (d2, target index), d2 = sum over axes, in axis
// order, of (q_a - p_a)^2, the same rounding numpy's row sums give. Ties (exactly equal d2) thus go
// to the smallest target index. scipy's cKDTree and small_gicp leave their tie order undefined, so
// tests that compare with them use data without ties.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <memory>
#include <mutex>
#include <numeric>
#include <stdexcept>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

#include "matcher.hpp"

namespace regcore {

namespace kdtree_detail {

// Default OpenMP threads for a batch of n queries (threads <= 0 in match / knn). Measured on the
// 2-core development machine (lidar pair at 0.25 m, warm start, back-to-back calls): 2 threads
// take 0.55x the 1-thread time from 600 queries on and 0.4-0.5x from 3000; below 2 chunks there is
// no parallel region at all. The threshold is set higher than that break-even because a parallel
// region whose worker thread is asleep or descheduled (a loaded machine, work between iterations)
// can cost far more than the ~100 us that 1000-2000 queries take on one thread.
constexpr std::size_t kParallelFrom = 2000;
// Query points per dynamic chunk: large enough to amortise the scheduler, small enough to balance
// far-off queries (which search longer) between threads.
constexpr int kChunk = 256;
// Build subtrees as OpenMP tasks from this many points on. Measured on the shared 2-core machine:
// at 6k, 30k and 64k points (the LiDAR target) two build threads were slower than one (the first
// splits are serial O(n) scans and the second thread was often descheduled), so only clouds well
// beyond our voxelised levels get a parallel build; the break-even on an idle machine is unmeasured.
constexpr std::size_t kParallelBuildFrom = 200000;

inline int default_threads(std::size_t n) {
#ifdef _OPENMP
  return n >= kParallelFrom ? omp_get_max_threads() : 1;
#else
  (void)n;
  return 1;
#endif
}

inline int resolve_threads(int threads, std::size_t n) {
  int t = threads > 0 ? threads : default_threads(n);
#ifndef _OPENMP
  t = 1;
#endif
  return std::max(1, t);
}

// Runs body(i) for i in [0, n), on t threads with dynamic chunks (t == 1: no parallel region).
template <class Body>
inline void parallel_for(std::size_t n, int t, const Body& body) {
  if (t <= 1 || n < static_cast<std::size_t>(2 * kChunk)) {
    for (std::size_t i = 0; i < n; ++i) body(i);
    return;
  }
  const std::int64_t nn = static_cast<std::int64_t>(n);
#pragma omp parallel for schedule(dynamic, kChunk) num_threads(t)
  for (std::int64_t i = 0; i < nn; ++i) body(static_cast<std::size_t>(i));
}

}  // namespace kdtree_detail

template <int D>
class KdTree : public Matcher {
  static_assert(D == 2 || D == 3, "KdTree is for 2D and 3D points");

 public:
  // Points per leaf: 4, 8, 12, 16, 24 and 32 measured (3D 1-NN, LiDAR pair at 0.25 m, cold and
  // warm): 8 is fastest or within noise of the fastest.
#ifndef REGCORE_KD_LEAF
#define REGCORE_KD_LEAF 8
#endif
  static constexpr std::uint32_t kLeafSize = REGCORE_KD_LEAF;

  // points: n x D row-major (copied; the tree keeps its own, reordered, copy). threads: the most
  // build threads (<= 0: all); the build is serial below kParallelBuildFrom points.
  KdTree(const double* points, std::size_t n, int threads = 0) : n_(n) {
    if (n > static_cast<std::size_t>(std::numeric_limits<std::uint32_t>::max() / 2))
      throw std::length_error("KdTree: too many points");
    // the build partitions (point, index) items in place: contiguous, no indirection
    items_.resize(n);
    for (std::size_t i = 0; i < n; ++i) {
      for (int a = 0; a < D; ++a) items_[i].p[a] = points[i * D + a];
      items_[i].index = static_cast<std::uint32_t>(i);
    }
    nodes_.resize(count_nodes(n));
    cells_.resize(nodes_.size());
    leaf_of_.resize(n);
    Cell all;
    for (int a = 0; a < D; ++a) {
      all.lo[a] = -std::numeric_limits<double>::infinity();
      all.hi[a] = std::numeric_limits<double>::infinity();
    }
    if (n == 0) {  // one empty leaf: every search finds nothing
      nodes_[0] = Node{0.0, 0.0, 0, 0, -1};
      cells_[0] = Cell{};
    } else {
      // threads only caps a parallel build: below kParallelBuildFrom points it is serial anyway
      const int t = n >= kdtree_detail::kParallelBuildFrom ? (threads > 0 ? threads : 0) : 1;
#ifdef _OPENMP
      if (t != 1) {
#pragma omp parallel num_threads(t > 0 ? t : omp_get_max_threads())
#pragma omp single nowait
        build(0, 0, 0, static_cast<std::uint32_t>(n), all, true);
      } else {
        build(0, 0, 0, static_cast<std::uint32_t>(n), all, false);
      }
#else
      (void)t;
      build(0, 0, 0, static_cast<std::uint32_t>(n), all, false);
#endif
    }
    // the points in tree order: a leaf's points are contiguous in memory
    pts_.resize(n * D);
    index_.resize(n);
    inv_.resize(n);  // input index -> tree order, for point_by_index (the warm start)
    for (std::size_t i = 0; i < n; ++i) {
      const std::uint32_t o = items_[i].index;
      for (int a = 0; a < D; ++a) pts_[i * D + a] = items_[i].p[a];
      index_[i] = static_cast<std::int64_t>(o);
      inv_[o] = static_cast<std::uint32_t>(i);
    }
    std::vector<Item>().swap(items_);
  }

  int dim() const override { return D; }
  std::size_t size() const override { return n_; }

  // The nearest target point of each query within max_dist (Matcher::match): dist[i] = sqrt(d2)
  // and idx[i] its target index when dist[i] <= max_dist, else +inf / -1. prev[i] >= 0 (the
  // previous iteration's match) seeds the search with that point's distance as the current best,
  // which prunes most of the tree when the pose moved little; the answer is the same.
  void match(const double* query, std::size_t n, double max_dist, double* dist, std::int64_t* idx,
             const std::int64_t* prev, int threads) const override {
    const int t = kdtree_detail::resolve_threads(threads, n);
    const double inf = std::numeric_limits<double>::infinity();
    // Search bound on d2, a little above max_dist^2 so that no point with sqrt(d2) <= max_dist is
    // pruned by the rounding of the square; the exact test dist <= max_dist is made at the end.
    const double bound = std::isfinite(max_dist) ? max_dist * max_dist * (1.0 + 1e-12) : inf;
    if (!(max_dist >= 0.0) || n_ == 0) {  // negative or NaN gate: nothing can match
      for (std::size_t i = 0; i < n; ++i) {
        dist[i] = inf;
        idx[i] = -1;
      }
      return;
    }
    if (prev != nullptr) std::call_once(safe_once_, [&] { init_safe(t); });
    kdtree_detail::parallel_for(n, t, [&](std::size_t i) {
      const double* q = query + i * D;
      double best = bound;
      std::int64_t bi = -1;
      std::size_t leaf = 0;
      bool done = false;
      if (prev != nullptr && prev[i] >= 0 && static_cast<std::size_t>(prev[i]) < n_) {
        const std::uint32_t pos = inv_[static_cast<std::size_t>(prev[i])];
        const double d2 = dist2(q, &pts_[static_cast<std::size_t>(pos) * D]);
        if (d2 <= best) {
          best = d2;
          bi = prev[i];
          leaf = leaf_of_[pos];
          done = d2 < safe2_[pos];  // q is inside the hint's "safe ball": it is the nearest
        }
      }
      if (!done) climb(bi >= 0 ? leaf : descend(q), q, best, bi);
      const double d = std::sqrt(best);
      if (bi >= 0 && d <= max_dist) {
        dist[i] = d;
        idx[i] = bi;
      } else {
        dist[i] = inf;
        idx[i] = -1;
      }
    });
  }

  // The k nearest target points of each of the n queries (n x D row-major), sorted by (d2, index)
  // ascending: idx / d2 are n x k row-major. The caller clamps k to [1, size()] (with k > size()
  // the missing entries would be -1 / +inf). threads <= 0: the default for n queries.
  void knn(const double* query, std::size_t n, int k, std::int64_t* idx, double* d2, int threads) const {
    const int t = kdtree_detail::resolve_threads(threads, n);
    const std::size_t kk = static_cast<std::size_t>(std::max(k, 0));
    if (kk == 0) return;
    kdtree_detail::parallel_for(n, t, [&](std::size_t i) {
      const double* q = query + i * D;
      std::int64_t* ri = idx + i * kk;
      double* rd = d2 + i * kk;
      for (std::size_t j = 0; j < kk; ++j) {
        ri[j] = -1;
        rd[j] = std::numeric_limits<double>::infinity();
      }
      double off[D] = {};
      k_nearest(0, q, 0.0, off, kk, ri, rd);
    });
  }

  // The target point with index j (as given to the constructor), D coordinates.
  const double* point_by_index(std::int64_t j) const { return &pts_[static_cast<std::size_t>(inv_[j]) * D]; }

 private:
  // Preorder layout: the left child of node i is i + 1, its right child is `right`. A leaf
  // (axis < 0) holds the tree-ordered points [begin, end). An inner node splits along `axis`:
  // every left point has coordinate <= lo, every right point >= hi (lo <= hi).
  struct Node {
    double lo, hi;
    std::uint32_t begin, end;  // leaf: point range; inner: end = right child
    std::int32_t axis;
  };
  // Every target point outside a node's subtree has, on some axis a, x_a <= lo[a] or x_a >= hi[a]
  // (the extents its ancestors' other children start at; +-inf: none). A query ball inside
  // (lo, hi) thus holds no point from elsewhere: the bottom-up search stops there.
  // (with the parent node: the climb reads both)
  struct Cell {
    double lo[D], hi[D];
    std::uint32_t parent;  // the root: itself
  };

  static double dist2(const double* q, const double* p) {
    // in axis order, as numpy sums the squared differences of a row
    double s = (q[0] - p[0]) * (q[0] - p[0]);
    for (int a = 1; a < D; ++a) s += (q[a] - p[a]) * (q[a] - p[a]);
    return s;
  }

  // Nodes of a subtree of c points: a leaf up to kLeafSize, else a node and two halves.
  static std::size_t count_nodes(std::size_t c) {
    if (c <= kLeafSize) return 1;
    const std::size_t l = c / 2;
    // both halves of an odd count differ by one: memoisation is not needed for the depth (~log2 c)
    return 1 + count_nodes(l) + count_nodes(c - l);
  }

  void build(std::size_t node, std::size_t parent, std::uint32_t begin, std::uint32_t end, const Cell& cell,
             bool tasks) {
    Node& nd = nodes_[node];
    cells_[node] = cell;
    cells_[node].parent = static_cast<std::uint32_t>(parent);
    const std::uint32_t c = end - begin;
    if (c <= kLeafSize) {
      nd.axis = -1;
      nd.begin = begin;
      nd.end = end;
      nd.lo = nd.hi = 0.0;
      for (std::uint32_t i = begin; i < end; ++i) leaf_of_[i] = static_cast<std::uint32_t>(node);
      return;
    }
    // split along the widest extent of the points (a median split keeps the tree balanced)
    double mn[D], mx[D];
    for (int a = 0; a < D; ++a) mn[a] = mx[a] = items_[begin].p[a];
    for (std::uint32_t i = begin + 1; i < end; ++i) {
      for (int a = 0; a < D; ++a) {
        const double v = items_[i].p[a];
        mn[a] = std::min(mn[a], v);
        mx[a] = std::max(mx[a], v);
      }
    }
    int axis = 0;
    for (int a = 1; a < D; ++a)
      if (mx[a] - mn[a] > mx[axis] - mn[axis]) axis = a;
    const std::uint32_t mid = begin + c / 2;
    std::nth_element(items_.begin() + begin, items_.begin() + mid, items_.begin() + end,
                     [axis](const Item& x, const Item& y) { return x.p[axis] < y.p[axis]; });
    double lo = items_[begin].p[axis];
    for (std::uint32_t i = begin + 1; i < mid; ++i) lo = std::max(lo, items_[i].p[axis]);
    nd.axis = axis;
    nd.lo = lo;
    nd.hi = items_[mid].p[axis];
    const std::size_t right = node + 1 + count_nodes(mid - begin);
    nd.begin = begin;
    nd.end = static_cast<std::uint32_t>(right);
    // the points outside the left child lie at x_axis >= hi (or outside this cell), those outside
    // the right child at x_axis <= lo
    Cell left_cell = cell, right_cell = cell;
    left_cell.hi[axis] = std::min(cell.hi[axis], nd.hi);
    right_cell.lo[axis] = std::max(cell.lo[axis], nd.lo);
    if (tasks && c >= kdtree_detail::kParallelBuildFrom / 2) {
#pragma omp task default(shared) firstprivate(node, begin, mid, left_cell)
      build(node + 1, node, begin, mid, left_cell, tasks);
      build(right, node, mid, end, right_cell, tasks);
#pragma omp taskwait
    } else {
      build(node + 1, node, begin, mid, left_cell, false);
      build(right, node, mid, end, right_cell, false);
    }
  }


  // Prune a cell whose lower bound exceeds the current best. The bound is kept incrementally
  // (a few additions and subtractions per level), so it may exceed the true squared distance to
  // the cell by a few ulps; the margin keeps the search exact. Cells at exactly the best distance
  // are visited: they may hold a tie with a smaller index.
  static bool prune(double cell_d2, double best) { return cell_d2 * (1.0 - 1e-12) > best; }

  // safe2_[pos] = (s / 2)^2 (1 - 1e-9), s the distance from target point pos to its nearest other
  // target point. A query q with |q - p|^2 < safe2_ has p as its strict nearest neighbour: for any
  // other point k, |q - p_k| >= s - |q - p| > s / 2 > |q - p| (triangle inequality), and the 1e-9
  // margin is far above the rounding of the computed squares; duplicates give s = 0, never safe.
  // In the loop's late iterations about a quarter of the warm starts end here (LiDAR pair at 0.25 m,
  // the pose 2 mm / 0.03 deg away). Computed once, on the first warm-started match (a build-time
  // pass would cost the preparation's knn-only trees a second search of every point).
  void init_safe(int threads) const {
    safe2_.assign(n_, 0.0);
    if (n_ < 2) {
      safe2_.assign(n_, std::numeric_limits<double>::infinity());
      return;
    }
    std::vector<std::int64_t> idx(2 * n_);
    std::vector<double> d2(2 * n_);
    knn(pts_.data(), n_, 2, idx.data(), d2.data(), threads);
    for (std::size_t i = 0; i < n_; ++i) safe2_[i] = 0.25 * d2[2 * i + 1] * (1.0 - 1e-9);
  }

  void scan_leaf(const Node& nd, const double* q, double& best, std::int64_t& bi) const {
    for (std::uint32_t i = nd.begin; i < nd.end; ++i) {
      const double d2 = dist2(q, &pts_[static_cast<std::size_t>(i) * D]);
      if (d2 < best || (d2 == best && (bi < 0 || index_[i] < bi))) {
        best = d2;
        bi = index_[i];
      }
    }
  }

  // The leaf whose region holds q (closer child at every node).
  std::size_t descend(const double* q) const {
    std::size_t node = 0;
    while (nodes_[node].axis >= 0) {
      const Node& nd = nodes_[node];
      const double v = q[nd.axis];
      node = v - nd.lo < nd.hi - v ? node + 1 : nd.end;
    }
    return node;
  }

  // True when every point outside the node's subtree is strictly farther from q than best:
  // such a point has |x_a - q_a| >= the distance from q_a to the cell bound on some axis a, and
  // the rounded squares and sums are monotone, so its d2 >= that term > best (exact, no margin).
  static bool inside(const Cell& c, const double* q, double best) {
    for (int a = 0; a < D; ++a) {
      const double l = q[a] - c.lo[a];
      const double h = c.hi[a] - q[a];
      if (!(l > 0.0 && l * l > best && h > 0.0 && h * h > best)) return false;
    }
    return true;
  }

  // Bottom-up search from a leaf (the warm start's, or q's own): scan it, then climb while the
  // query ball around q with the current best radius leaves the current subtree, searching each
  // sibling subtree top down. The same answer as a search from the root, but with a good start
  // most queries stop after the first leaf or two (a near match of the previous pose).
  void climb(std::size_t node, const double* q, double& best, std::int64_t& bi) const {
    scan_leaf(nodes_[node], q, best, bi);
    while (node != 0) {
      const Cell& cell = cells_[node];
      if (inside(cell, q, best)) return;
      const std::size_t p = cell.parent;
      const Node& pn = nodes_[p];
      const int a = pn.axis;
      std::size_t sib;
      double o;
      if (node == p + 1) {  // we come from the left child: its sibling starts at x_a >= hi
        sib = pn.end;
        const double dh = pn.hi - q[a];
        o = dh > 0.0 ? dh * dh : 0.0;
      } else {
        sib = p + 1;
        const double dl = q[a] - pn.lo;
        o = dl > 0.0 ? dl * dl : 0.0;
      }
      if (!prune(o, best)) {
        double off[D] = {};
        off[a] = o;
        nearest(sib, q, o, off, best, bi);
      }
      node = p;
    }
  }

  // Which child of an inner node the search enters first (the one nearer to q along the split
  // axis), and the squared distance from q to the farther child's extent along that axis (0 when
  // q lies inside it): the exact and the k-nearest search descend alike.
  struct Descent {
    std::size_t near_child, far_child;
    double far_off;
  };

  static Descent descend(std::size_t node, const Node& nd, const double* q) {
    const double v = q[nd.axis];
    const double dl = v - nd.lo;  // > 0: q is right of the left child's extent
    const double dh = nd.hi - v;  // > 0: q is left of the right child's extent
    if (dl < dh)  // closer to the left child
      return {node + 1, nd.end, dh > 0.0 ? dh * dh : 0.0};
    return {nd.end, node + 1, dl > 0.0 ? dl * dl : 0.0};
  }

  void nearest(std::size_t node, const double* q, double cell_d2, double* off, double& best,
               std::int64_t& bi) const {
    const Node& nd = nodes_[node];
    if (nd.axis < 0) {
      scan_leaf(nd, q, best, bi);
      return;
    }
    const Descent c = descend(node, nd, q);
    nearest(c.near_child, q, cell_d2, off, best, bi);
    const double old = off[nd.axis];
    const double far_d2 = cell_d2 + c.far_off - old;
    if (!prune(far_d2, best)) {
      off[nd.axis] = c.far_off;
      nearest(c.far_child, q, far_d2, off, best, bi);
      off[nd.axis] = old;
    }
  }

  // k-nearest: rd / ri hold the k best so far, sorted by (d2, index); rd[k-1] is the bound.
  void k_nearest(std::size_t node, const double* q, double cell_d2, double* off, std::size_t k,
                 std::int64_t* ri, double* rd) const {
    const Node& nd = nodes_[node];
    if (nd.axis < 0) {
      for (std::uint32_t i = nd.begin; i < nd.end; ++i) {
        const double d2 = dist2(q, &pts_[static_cast<std::size_t>(i) * D]);
        const std::int64_t id = index_[i];
        if (!less(d2, id, rd[k - 1], ri[k - 1])) continue;
        std::size_t j = k - 1;  // insertion into the sorted list
        while (j > 0 && less(d2, id, rd[j - 1], ri[j - 1])) {
          rd[j] = rd[j - 1];
          ri[j] = ri[j - 1];
          --j;
        }
        rd[j] = d2;
        ri[j] = id;
      }
      return;
    }
    const Descent c = descend(node, nd, q);
    k_nearest(c.near_child, q, cell_d2, off, k, ri, rd);
    const double old = off[nd.axis];
    const double far_d2 = cell_d2 + c.far_off - old;
    if (!prune(far_d2, rd[k - 1])) {
      off[nd.axis] = c.far_off;
      k_nearest(c.far_child, q, far_d2, off, k, ri, rd);
      off[nd.axis] = old;
    }
  }

  // (d2, index) lexicographic; index -1 (an empty slot) is larger than any point at +inf
  static bool less(double d2, std::int64_t i, double d2b, std::int64_t ib) {
    return d2 < d2b || (d2 == d2b && (ib < 0 || i < ib));
  }

  std::size_t n_;
  struct Item {
    double p[D];
    std::uint32_t index;
  };
  std::vector<Item> items_;           // the points with their input index, during the build only
  std::vector<Node> nodes_;
  std::vector<double> pts_;           // n x D, tree order
  std::vector<std::int64_t> index_;   // tree order -> input index
  std::vector<std::uint32_t> inv_;    // input index -> tree order
  mutable std::once_flag safe_once_;     // safe2_ is filled on the first warm-started match
  mutable std::vector<double> safe2_;   // tree order -> squared "safe" radius (init_safe)
  std::vector<Cell> cells_;            // node -> its Cell and parent
  std::vector<std::uint32_t> leaf_of_;  // tree order -> its leaf node
};

// The tree of either dimension behind one type: what Python's _core.KdTree holds, and what the
// loop receives as a Matcher (tree2() / tree3() give the typed tree, e.g. for knn).
class AnyKdTree : public Matcher {
 public:
  // points: n x d row-major (d = 2 or 3); threads: build threads and the default for queries
  // (<= 0: by batch size, kdtree_detail::default_threads).
  AnyKdTree(const double* points, std::size_t n, int d, int threads = 0) : threads_(threads) {
    if (d == 2)
      t2_ = std::make_unique<KdTree<2>>(points, n, threads);
    else if (d == 3)
      t3_ = std::make_unique<KdTree<3>>(points, n, threads);
    else
      throw std::invalid_argument("KdTree: points must be 2D or 3D");
  }

  int dim() const override { return t2_ ? 2 : 3; }
  std::size_t size() const override { return t2_ ? t2_->size() : t3_->size(); }
  int threads() const { return threads_; }

  void match(const double* query, std::size_t n, double max_dist, double* dist, std::int64_t* idx,
             const std::int64_t* prev, int threads) const override {
    const int t = threads > 0 ? threads : threads_;
    if (t2_)
      t2_->match(query, n, max_dist, dist, idx, prev, t);
    else
      t3_->match(query, n, max_dist, dist, idx, prev, t);
  }

  void knn(const double* query, std::size_t n, int k, std::int64_t* idx, double* d2, int threads) const {
    const int t = threads > 0 ? threads : threads_;
    if (t2_)
      t2_->knn(query, n, k, idx, d2, t);
    else
      t3_->knn(query, n, k, idx, d2, t);
  }

  const KdTree<2>* tree2() const { return t2_.get(); }
  const KdTree<3>* tree3() const { return t3_.get(); }

 private:
  int threads_;
  std::unique_ptr<KdTree<2>> t2_;
  std::unique_ptr<KdTree<3>> t3_;
};

}  // namespace regcore
