// The association contract shared by the kd-tree (loop.cpp) and the projective matchers
// (projective.cpp): the nearest target point of each query point, within a distance gate.
#pragma once

#include <cstddef>
#include <cstdint>

namespace regcore {

// A nearest-neighbour index of one target cloud (target frame, metres), built once per level.
// Mirrors registration.correspondences.associate.Matcher (Python).
class Matcher {
 public:
  virtual ~Matcher() = default;

  // Spatial dimension of the target points (2 or 3).
  virtual int dim() const = 0;

  // Number of target points.
  virtual std::size_t size() const = 0;

  // For each of the n query points (row-major n x dim(), already in the target frame):
  // dist[i] = Euclidean distance to its match and idx[i] = the target index, or +inf / -1 when
  // there is none within max_dist (+inf: no gate). prev, when not null, holds each query's match
  // of the previous iteration (-1: none): a hint that may speed the search but never changes
  // the answer. threads: OpenMP threads (<= 0: the matcher's default).
  virtual void match(const double* query, std::size_t n, double max_dist, double* dist,
                     std::int64_t* idx, const std::int64_t* prev, int threads) const = 0;
};

}  // namespace regcore
