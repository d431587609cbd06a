// The symmetric 3x3 eigenproblem by the cyclic Jacobi method, shared by the preparation's PCA
// normals (prepare.cpp) and the scene profile's local plane fits (scene.cpp).
#pragma once

#include <algorithm>
#include <cmath>

#include <Eigen/Core>

namespace regcore {

// Eigenvalues (ascending, in ev) and the unit eigenvector of the smallest of a symmetric 3x3 A by
// the cyclic Jacobi method (Rutishauser's formulation of the rotations, Handbook for Automatic
// Computation II, 1971), for pca_normals: it is as accurate as numpy's LAPACK eigh (errors of
// eps / eigengap), where Eberly's closed form loses half the digits as two eigenvalues approach
// each other (the arccos of the cubic's discriminant is ill-conditioned there): measured on the
// LiDAR pair at 0.25 m, normals 6.6e-7 apart from eigh's at a relative eigengap of 3e-5.
// Converges quadratically: 3-5 sweeps of three rotations.
inline Eigen::Vector3d smallest_eigvec_jacobi(const Eigen::Matrix3d& A, double ev[3]) {
  double a[3][3];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) a[i][j] = A(i, j);
  double v[3][3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
  constexpr int pairs[3][2] = {{0, 1}, {0, 2}, {1, 2}};
  for (int sweep = 0; sweep < 16; ++sweep) {
    bool rotated = false;
    for (const auto& pq : pairs) {
      const int p = pq[0], q = pq[1], r = 3 - p - q;
      const double apq = a[p][q];
      if (apq == 0.0) continue;
      // negligible against both diagonal entries: the rotation would not change them
      const double g = 100.0 * std::abs(apq);
      if (std::abs(a[p][p]) + g == std::abs(a[p][p]) && std::abs(a[q][q]) + g == std::abs(a[q][q])) {
        a[p][q] = a[q][p] = 0.0;
        continue;
      }
      rotated = true;
      const double theta = (a[q][q] - a[p][p]) / (2.0 * apq);
      const double t = std::abs(theta) > 1e150 ? 0.5 / theta
                                               : (theta >= 0 ? 1.0 : -1.0) / (std::abs(theta) + std::sqrt(theta * theta + 1.0));
      const double c = 1.0 / std::sqrt(t * t + 1.0), s = t * c, tau = s / (1.0 + c);
      a[p][p] -= t * apq;
      a[q][q] += t * apq;
      a[p][q] = a[q][p] = 0.0;
      const double arp = a[r][p], arq = a[r][q];
      a[r][p] = a[p][r] = arp - s * (arq + tau * arp);
      a[r][q] = a[q][r] = arq + s * (arp - tau * arq);
      for (int i = 0; i < 3; ++i) {
        const double vip = v[i][p], viq = v[i][q];
        v[i][p] = vip - s * (viq + tau * vip);
        v[i][q] = viq + s * (vip - tau * viq);
      }
    }
    if (!rotated) break;
  }
  int lo = 0;
  for (int i = 1; i < 3; ++i)
    if (a[i][i] < a[lo][lo]) lo = i;
  ev[0] = a[0][0], ev[1] = a[1][1], ev[2] = a[2][2];
  std::sort(ev, ev + 3);
  return Eigen::Vector3d(v[0][lo], v[1][lo], v[2][lo]);
}

}  // namespace regcore
