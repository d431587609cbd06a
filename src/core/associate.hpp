// One association at a pose, as registration.correspondences.associate.associate does it:
// transform the source, nearest neighbours within the distance gate, then the normal gate, the
// mutual check and trimming. Shared by the loop (loop.cpp) and its Python test hook.
// Implemented in association.cpp.
#pragma once

#include <cstddef>
#include <cstdint>
#include <limits>
#include <vector>

#include "matcher.hpp"

namespace regcore {

struct AssociationOptions {
  // distance gate (m); +inf: none
  double max_distance = std::numeric_limits<double>::infinity();
  // keep a pair when |n_s^T R^T n_t| >= normal_gate_min (Python passes cos(theta_max) - 1e-12,
  // exactly what weighting.gates.normal_gate compares with); NaN: no normal gate
  double normal_gate_min = std::numeric_limits<double>::quiet_NaN();
  bool mutual = false;
  // share of the gated pairs kept (weighting.trimming.trim, min_keep 3); >= 1: no trimming;
  // < 0: the share estimated from the pairs' distances (weighting.trimming.auto_ratio)
  double trim_ratio = 1.0;
  // OpenMP threads; <= 0: the matcher's default
  int threads = 0;
};

struct Association {
  std::vector<double> src_t;        // n x d: every source point at the pose (row-major)
  std::vector<double> dist;         // n: distance to its match, +inf where none
  std::vector<std::int64_t> idx;    // n: its target index, -1 where none (also the next warm start)
  std::vector<std::int64_t> sel;    // K: kept source indices, increasing
  std::vector<std::int64_t> tidx;   // K: their target indices
};

// src: n x d source points, src_normals: n x d or nullptr (needed by the normal gate);
// tgt_points / tgt_normals: the matcher's target, m x d (tgt_normals nullptr without the gate);
// T: (d+1) x (d+1) row-major pose mapping source into target. warm: use out.idx (from the previous
// call on the same source) as the matcher's hint. Fills every field of out.
void associate(const Matcher& matcher, const double* src, const double* src_normals, std::size_t n, int d,
               const double* tgt_points, const double* tgt_normals, std::size_t m, const double* T,
               const AssociationOptions& opt, Association& out, bool warm);

}  // namespace regcore
