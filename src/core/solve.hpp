// One Gauss-Newton (or closed-form) step of each variant on fixed, weighted pairs: the residuals,
// the normal equations H xi = -g of a left increment exp(xi) T, the priors and the degeneracy-aware
// solve. Each function mirrors the numpy function named in its comment (registration/solvers/*.py):
// same formulas, same branches, same thresholds; only the summation order differs (rounding).
#pragma once

#include <Eigen/Dense>
#include <cmath>
#include <functional>
#include <optional>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

#include "lie.hpp"

namespace regcore {

enum class Variant { PointToPoint, PointToNormal, Gicp };

// solvers.base.MIN_LEVER_ARM: floor of the lever arms (m), above float64's underflow once squared
constexpr double kMinLeverArm = 1e-150;
// below this many pairs a reduction runs on one thread (a parallel region costs more)
constexpr std::size_t kParallelFrom = 8192;

inline int thread_count(int threads) {
#ifdef _OPENMP
  return threads > 0 ? threads : omp_get_max_threads();
#else
  (void)threads;
  return 1;
#endif
}

// sum over i < n of body(acc, i), in a deterministic order for a given thread count: n is cut
// into one contiguous chunk per thread, each summed in index order, the partial sums then added
// in chunk order (OpenMP's own reduction clause leaves the combining order unspecified).
template <class Acc, class Body>
Acc reduce(std::size_t n, int threads, const Acc& zero, Body body) {
  const int nt = n >= kParallelFrom ? thread_count(threads) : 1;
  if (nt <= 1) {
    Acc acc = zero;
    for (std::size_t i = 0; i < n; ++i) body(acc, i);
    return acc;
  }
  std::vector<Acc> part(static_cast<std::size_t>(nt), zero);
#pragma omp parallel for num_threads(nt) schedule(static, 1)
  for (int c = 0; c < nt; ++c) {
    const std::size_t b = n * static_cast<std::size_t>(c) / nt, e = n * static_cast<std::size_t>(c + 1) / nt;
    for (std::size_t i = b; i < e; ++i) body(part[c], i);
  }
  Acc acc = part[0];
  for (int c = 1; c < nt; ++c) acc += part[c];
  return acc;
}

// solvers.base.Pairs: fixed correspondences in the (centred) target frame, one column per pair.
template <int D>
struct Pairs {
  Eigen::Matrix<double, D, Eigen::Dynamic> src;  // source points at the current pose
  Eigen::Matrix<double, D, Eigen::Dynamic> tgt;  // matched target points
  Eigen::Matrix<double, D, Eigen::Dynamic> nrm;  // their unit normals (0 columns: none)
  std::vector<Eigen::Matrix<double, D, D>> info;  // GICP: (C_q + R C_p R^T + 1e-9 I)^-1 (empty: none)
  std::size_t size() const { return static_cast<std::size_t>(src.cols()); }
  bool has_normals() const { return nrm.cols() > 0; }
};

// solvers.prior.make_prior's terms: Tikhonov lambda ||log(T T_init^-1)||^2 and a prior pose with
// its information, ||log(T T_prior^-1)||^2_Omega, linearised to first order (H += Omega,
// g += Omega e0).
template <int D>
struct PriorTerms {
  using S = Se<D>;
  double tikhonov = 0.0;
  typename S::Pose init_inv = S::Pose::Identity();
  bool has_pose = false;
  typename S::Pose prior_inv = S::Pose::Identity();
  typename S::Hess information = S::Hess::Zero();

  void add(typename S::Hess& H, typename S::Twist& g, const typename S::Pose& T) const {
    if (tikhonov > 0.0) {
      H += tikhonov * S::Hess::Identity();
      const typename S::Pose E = T * init_inv;
      g += tikhonov * lie::log<D>(E);
    }
    if (has_pose) {
      const typename S::Pose E = T * prior_inv;
      const typename S::Twist e0 = lie::log<D>(E);
      H += information;
      g += information * e0;
    }
  }
};

// The prior of one step: the terms and the pose they are evaluated at (the pose before the step).
template <int D>
struct StepPrior {
  const PriorTerms<D>* terms = nullptr;
  const typename Se<D>::Pose* T = nullptr;
  explicit operator bool() const { return terms != nullptr; }
};

// solvers.base.Truncation: directions whose scaled eigenvalue is below threshold times the
// largest get no step (solution remapping, Zhang, Kaess & Singh, ICRA 2016); which directions are
// weak is decided on the geometry of the pairs (unit weights) when the weighted system looks weak.
template <int D>
struct Truncation {
  static constexpr int R = D == 2 ? 1 : 3;
  double threshold = 0.0;
  Eigen::Matrix<double, R, 1> rotation_scale;
  std::function<typename Se<D>::Hess()> geometry;  // empty: the weighted system decides
  bool always_geometry = false;  // decide on geometry even when the weighted system looks well constrained
};

// solvers.base.rotation_scales: the RMS lever arm (m) of each rotation axis through the origin.
template <int D>
Eigen::Matrix<double, Truncation<D>::R, 1> rotation_scales(const Eigen::Matrix<double, D, Eigen::Dynamic>& p) {
  const double k_pts = static_cast<double>(std::max<Eigen::Index>(p.cols(), 1));
  Eigen::Matrix<double, D, 1> sq = Eigen::Matrix<double, D, 1>::Zero();
  for (Eigen::Index i = 0; i < p.cols(); ++i) sq += p.col(i).cwiseProduct(p.col(i));
  sq /= k_pts;  // mean squared coordinate per axis
  Eigen::Matrix<double, Truncation<D>::R, 1> L;
  if constexpr (D == 2) {
    L(0) = std::sqrt(sq.sum());
  } else {
    const double tot = sq.sum();
    for (int a = 0; a < 3; ++a) L(a) = std::sqrt(tot - sq(a));
  }
  return L;
}

// solvers.base.twist_scales: diag(S) = (1 for translation, lever arms floored at MIN_LEVER_ARM).
template <int D>
typename Se<D>::Twist twist_scales(const Eigen::Matrix<double, Truncation<D>::R, 1>& L) {
  typename Se<D>::Twist s = Se<D>::Twist::Ones();
  for (int a = 0; a < Truncation<D>::R; ++a) s(D + a) = std::max(L(a), kMinLeverArm);
  return s;
}

template <int D>
typename Se<D>::Hess scaled(const typename Se<D>::Hess& H, const typename Se<D>::Twist& s) {
  return H.cwiseQuotient(s * s.transpose());  // S^-1 H S^-1, element by element as numpy does
}

inline double det3(const Eigen::Matrix3d& M) {
  return M(0, 0) * (M(1, 1) * M(2, 2) - M(1, 2) * M(2, 1)) - M(0, 1) * (M(1, 0) * M(2, 2) - M(1, 2) * M(2, 0)) +
         M(0, 2) * (M(1, 0) * M(2, 1) - M(1, 1) * M(2, 0));
}

// solvers.base.has_weak_direction: an eigenvalue of the scaled H below threshold times the
// largest. 3x3 first tries the eigenvalue-free bound l1 / l3 >= 4 det / tr^3 of _solve3.
template <int D>
bool has_weak_direction(const typename Se<D>::Hess& H, double threshold,
                        const Eigen::Matrix<double, Truncation<D>::R, 1>& L) {
  const typename Se<D>::Hess Hs = scaled<D>(H, twist_scales<D>(L));
  if constexpr (D == 2) {
    const double tr = Hs.trace();
    if (tr > 0.0 && 4.0 * det3(Hs) >= threshold * std::pow(tr, 3.0)) return false;
  }
  Eigen::SelfAdjointEigenSolver<typename Se<D>::Hess> es(Hs, Eigen::EigenvaluesOnly);
  const auto& lam = es.eigenvalues();
  return !(lam(Se<D>::K - 1) > 0.0) || lam(0) < threshold * lam(Se<D>::K - 1);
}

// solvers.base._solve3: -H^-1 g for a well-conditioned 3x3 by Cramer's rule (the 2D fast path),
// or nothing unless the scaled system (S = diag(1, 1, L)) is certainly better conditioned than
// threshold: with l1 <= l2 <= l3, l2 l3 <= tr^2 / 4 and l3 <= tr, so l1 / l3 >= 4 det / tr^3.
inline std::optional<Eigen::Vector3d> solve3(const Eigen::Matrix3d& H, const Eigen::Vector3d& g, double threshold,
                                             double L) {
  const double a = H(0, 0), b = H(0, 1), c = H(0, 2), e = H(1, 1), f = H(1, 2), i = H(2, 2);
  if (!(a > 0.0 && e > 0.0 && i > 0.0)) return std::nullopt;
  const double A = e * i - f * f;
  const double B = c * f - b * i;
  const double C = b * f - c * e;
  const double det = a * A + b * B + c * C;
  const double tr = a + e + i / (L * L);  // trace of the scaled matrix (its det is det / L^2)
  if (!(det > threshold * 0.25 * std::pow(tr, 3.0) * L * L) || !std::isfinite(det)) return std::nullopt;
  const double Dd = a * i - c * c;
  const double E = b * c - a * f;
  const double F = a * e - b * b;
  return Eigen::Vector3d(-(A * g(0) + B * g(1) + C * g(2)) / det, -(B * g(0) + Dd * g(1) + E * g(2)) / det,
                         -(C * g(0) + E * g(1) + F * g(2)) / det);
}

// solvers.base._restricted_solve: the y minimising Hs y = -gs on the span U of Hg's strong
// eigenvectors, (U^T Hs U) a = -U^T gs, y = U a. Sign-invariant in U's and Vr's columns.
template <int K>
Eigen::Matrix<double, K, 1> restricted_solve(const Eigen::Matrix<double, K, K>& Hs, const Eigen::Matrix<double, K, 1>& gs,
                                             const Eigen::Matrix<double, K, K>& Hg, double threshold) {
  using Dyn = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, K, K>;
  using DynV = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, K, 1>;
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, K, K>> eg(Hg);
  const auto& lam_g = eg.eigenvalues();
  const double cut = threshold * lam_g(K - 1);
  int m = 0;
  for (int j = 0; j < K; ++j) m += lam_g(j) > cut ? 1 : 0;
  Eigen::Matrix<double, K, K> Ufull = Eigen::Matrix<double, K, K>::Zero();
  int col = 0;
  for (int j = 0; j < K; ++j)
    if (lam_g(j) > cut) Ufull.col(col++) = eg.eigenvectors().col(j);
  if (m == 0) return Eigen::Matrix<double, K, 1>::Zero();
  const auto U = Ufull.leftCols(m);
  const Dyn Hr = U.transpose() * Hs * U;
  Eigen::SelfAdjointEigenSolver<Dyn> er(Hr);
  const DynV lr = er.eigenvalues();
  const Dyn& Vr = er.eigenvectors();
  DynV inv(m);
  for (int j = 0; j < m; ++j) inv(j) = lr(j) > 1e-10 * lr(m - 1) ? 1.0 / (lr(j) > 0.0 ? lr(j) : 1.0) : 0.0;
  const DynV ug = U.transpose() * gs;
  const DynV a = Vr * inv.cwiseProduct(Vr.transpose() * ug);
  return -(U * a);
}

// solvers.base.solve_increment: (H + H_p) xi = -(g + g_p), exp(xi); nothing when unusable.
// Without a truncation only the numerically singular directions (below 1e-10) get no step.
template <int D>
std::optional<typename Se<D>::Pose> solve_increment(typename Se<D>::Hess H, typename Se<D>::Twist g,
                                                    const StepPrior<D>& prior, const Truncation<D>* trunc) {
  using S = Se<D>;
  constexpr int K = S::K;
  const typename S::Hess H_data = H;
  if (prior) prior.terms->add(H, g, *prior.T);
  double thr = 1e-10;
  Eigen::Matrix<double, Truncation<D>::R, 1> L = Eigen::Matrix<double, Truncation<D>::R, 1>::Ones();
  bool always = false;
  bool has_geometry = false;
  if (trunc != nullptr) {
    thr = trunc->threshold;
    L = trunc->rotation_scale.cwiseMax(kMinLeverArm);
    always = trunc->always_geometry;
    has_geometry = static_cast<bool>(trunc->geometry);
  }
  if constexpr (D == 2) {
    if (!always) {
      if (auto xi = solve3(H, g, thr, L(0))) return lie::exp_se2((*xi)(0), (*xi)(1), (*xi)(2));
    }
  }
  if (!H.allFinite() || !g.allFinite()) return std::nullopt;
  // scaled system (S^-1 H S^-1) y = -S^-1 g with xi = S^-1 y
  const typename S::Twist s = twist_scales<D>(L);
  const typename S::Hess Hs = scaled<D>(H, s);
  const typename S::Twist gs = g.cwiseQuotient(s);
  if (!always) {
    Eigen::SelfAdjointEigenSolver<typename S::Hess> es(Hs);
    if (es.info() != Eigen::Success) return std::nullopt;
    const auto& lam = es.eigenvalues();
    const double top = lam(K - 1);
    if (!(top > 0.0) || !std::isfinite(top)) return std::nullopt;
    bool any_weak = false;
    typename S::Twist inv;
    for (int j = 0; j < K; ++j) {
      const bool weak = lam(j) <= thr * top;
      any_weak = any_weak || weak;
      inv(j) = weak ? 0.0 : 1.0 / (lam(j) > 0.0 ? lam(j) : 1.0);
    }
    if (!(any_weak && has_geometry)) {  // no step along the weak eigenvectors
      const auto& V = es.eigenvectors();
      const typename S::Twist y = V * inv.cwiseProduct(V.transpose() * gs);
      return lie::exp<D>(typename S::Twist((-y).cwiseQuotient(s)));
    }
  }
  // weak by the weights (or point-to-point's own Hessian, which never is): decide on the
  // geometry, plus the prior's own terms
  const typename S::Hess Hg = scaled<D>(typename S::Hess(trunc->geometry() + (H - H_data)), s);
  const typename S::Twist y = restricted_solve<K>(Hs, gs, Hg, thr);
  return lie::exp<D>(typename S::Twist(y.cwiseQuotient(s)));
}

// ---------------------------------------------------------------- the variants' algebra

// d s / d omega applied: 2D the scalar s_x n_y - s_y n_x; 3D s x n (point_to_normal.normal_jacobian)
template <int D>
Eigen::Matrix<double, Se<D>::K, 1> normal_row(const Eigen::Matrix<double, D, 1>& s, const Eigen::Matrix<double, D, 1>& n) {
  Eigen::Matrix<double, Se<D>::K, 1> a;
  a.template head<D>() = n;
  if constexpr (D == 2) {
    a(2) = s(0) * n(1) - s(1) * n(0);
  } else {
    a(3) = s(1) * n(2) - s(2) * n(1);
    a(4) = s(2) * n(0) - s(0) * n(2);
    a(5) = s(0) * n(1) - s(1) * n(0);
  }
  return a;
}

// the Jacobian (D x K) of exp(xi) s at xi = 0: [I, J s] (solvers.base.point_jacobian):
// 2D J s = (-s_y, s_x); 3D -[s]x = [[0, z, -y], [-z, 0, x], [y, -x, 0]]
template <int D>
Eigen::Matrix<double, D, Se<D>::K> point_jacobian(const Eigen::Matrix<double, D, 1>& s) {
  Eigen::Matrix<double, D, Se<D>::K> J = Eigen::Matrix<double, D, Se<D>::K>::Zero();
  J.template leftCols<D>().setIdentity();
  if constexpr (D == 2) {
    J(0, 2) = -s(1);
    J(1, 2) = s(0);
  } else {
    J(0, 4) = s(2);
    J(0, 5) = -s(1);
    J(1, 3) = -s(2);
    J(1, 5) = s(0);
    J(2, 3) = s(1);
    J(2, 4) = -s(0);
  }
  return J;
}

// residuals of each variant (solvers.*.residuals): Euclidean distance, signed distance along
// the target normal, Mahalanobis norm under the pair's information.
template <int D>
void residuals(Variant v, const Pairs<D>& p, std::vector<double>& r, int threads) {
  const std::size_t n = p.size();
  r.resize(n);
  const int nt = n >= kParallelFrom ? thread_count(threads) : 1;
#pragma omp parallel for num_threads(nt) schedule(static) if (nt > 1)
  for (std::ptrdiff_t i = 0; i < static_cast<std::ptrdiff_t>(n); ++i) {
    const Eigen::Matrix<double, D, 1> e = p.src.col(i) - p.tgt.col(i);
    if (v == Variant::PointToPoint) {
      r[i] = std::sqrt(e.squaredNorm());
    } else if (v == Variant::PointToNormal) {
      r[i] = e.dot(p.nrm.col(i));
    } else {
      r[i] = std::sqrt(std::max(e.dot(p.info[i] * e), 0.0));
    }
  }
}

// G = sum w [a | r][a | r]^T with a = normal_row: H and g of point-to-line / point-to-plane from
// one Gram matrix (point_to_normal.PointToNormal.linearize); unit weights where w > 0 for the
// geometry (when unit_weights).
template <int D>
void normal_system(const Pairs<D>& p, const std::vector<double>& w, const std::vector<double>* r, bool unit_weights,
                   typename Se<D>::Hess& H, typename Se<D>::Twist& g, int threads) {
  constexpr int K = Se<D>::K;
  using G = Eigen::Matrix<double, K + 1, K + 1>;
  const G sum = reduce(p.size(), threads, G(G::Zero()), [&](G& acc, std::size_t i) {
    const double wi = unit_weights ? (w[i] > 0.0 ? 1.0 : 0.0) : w[i];
    Eigen::Matrix<double, K + 1, 1> a;
    a.template head<K>() = normal_row<D>(p.src.col(i), p.nrm.col(i));
    a(K) = r == nullptr ? 0.0 : (*r)[i];
    // the lower triangle of w a a^T, each entry (w a_j) a_l as numpy's (Ar.T * w) @ Ar forms it
    for (int j = 0; j <= K; ++j) {
      const double wa = wi * a(j);
      for (int l = j; l <= K; ++l) acc(l, j) += wa * a(l);
    }
  });
  const G full = sum.template selfadjointView<Eigen::Lower>();
  H = full.template topLeftCorner<K, K>();
  g = full.template block<K, 1>(0, K);
}

// GICP (gicp.GICP.linearize): H = sum w J^T M J (symmetrised), g = sum w (M J)^T e.
template <int D>
void gicp_system(const Pairs<D>& p, const std::vector<double>& w, bool unit_weights, typename Se<D>::Hess& H,
                 typename Se<D>::Twist& g, int threads) {
  constexpr int K = Se<D>::K;
  struct Acc {
    typename Se<D>::Hess H;
    typename Se<D>::Twist g;
    Acc& operator+=(const Acc& o) {
      H += o.H;
      g += o.g;
      return *this;
    }
  };
  Acc zero{Se<D>::Hess::Zero(), Se<D>::Twist::Zero()};
  const Acc sum = reduce(p.size(), threads, zero, [&](Acc& acc, std::size_t i) {
    const double wi = unit_weights ? (w[i] > 0.0 ? 1.0 : 0.0) : w[i];
    const Eigen::Matrix<double, D, K> J = point_jacobian<D>(p.src.col(i));
    const Eigen::Matrix<double, D, K> MJ = wi * (p.info[i] * J);
    acc.H.noalias() += MJ.transpose() * J;
    acc.g.noalias() += MJ.transpose() * (p.src.col(i) - p.tgt.col(i));
  });
  H = 0.5 * (sum.H + sum.H.transpose());
  g = sum.g;
  (void)K;
}

// point_to_point.PointToPoint.linearize: the closed forms of sum w J^T J and sum w J^T e.
template <int D>
void point_system(const Pairs<D>& p, const std::vector<double>& w, typename Se<D>::Hess& H, typename Se<D>::Twist& g,
                  int threads) {
  using V = Eigen::Matrix<double, D, 1>;
  using M = Eigen::Matrix<double, D, D>;
  struct Acc {
    double W, ss;  // sum w, 2D: sum w |s|^2
    V ws, we;
    M S;           // 3D: sum w s s^T
    double rot2;   // 2D: sum w (s_x e_y - s_y e_x)
    Eigen::Vector3d sxe;  // 3D: sum w s x e
    Acc& operator+=(const Acc& o) {
      W += o.W; ss += o.ss; ws += o.ws; we += o.we; S += o.S; rot2 += o.rot2; sxe += o.sxe;
      return *this;
    }
  };
  Acc zero{0.0, 0.0, V::Zero(), V::Zero(), M::Zero(), 0.0, Eigen::Vector3d::Zero()};
  const Acc a = reduce(p.size(), threads, zero, [&](Acc& acc, std::size_t i) {
    const V s = p.src.col(i);
    const V e = s - p.tgt.col(i);
    const double wi = w[i];
    acc.W += wi;
    acc.ws += wi * s;
    acc.we += wi * e;
    if constexpr (D == 2) {
      acc.ss += wi * s.squaredNorm();
      acc.rot2 += wi * (s(0) * e(1) - s(1) * e(0));
    } else {
      acc.S.noalias() += (wi * s) * s.transpose();
      acc.sxe += wi * Eigen::Vector3d(s).cross(Eigen::Vector3d(e));
    }
  });
  if constexpr (D == 2) {
    H << a.W, 0.0, -a.ws(1), 0.0, a.W, a.ws(0), -a.ws(1), a.ws(0), a.ss;
    g << a.we(0), a.we(1), a.rot2;
  } else {
    H.setZero();
    H.template topLeftCorner<3, 3>() = a.W * Eigen::Matrix3d::Identity();
    const Eigen::Matrix3d wx = lie::skew(Eigen::Vector3d(a.ws));
    H.template topRightCorner<3, 3>() = -wx;
    H.template bottomLeftCorner<3, 3>() = wx;
    H.template bottomRightCorner<3, 3>() = a.S.trace() * Eigen::Matrix3d::Identity() - a.S;
    g.template head<3>() = a.we;
    g.template tail<3>() = a.sxe;
  }
}

// point_to_point.procrustes: the weighted rigid fit (Arun, Huang & Blostein, PAMI 1987) about
// the weighted centroids; 2D theta = atan2(h12 - h21, h11 + h22), 3D Kabsch by SVD with the
// reflection fixed by the determinant (Umeyama, PAMI 1991).
template <int D>
typename Se<D>::Pose procrustes(const Pairs<D>& p, const std::vector<double>& w, int threads) {
  using V = Eigen::Matrix<double, D, 1>;
  using M = Eigen::Matrix<double, D, D>;
  struct C {
    double W;
    V ps, qs;
    C& operator+=(const C& o) {
      W += o.W; ps += o.ps; qs += o.qs;
      return *this;
    }
  };
  const C c = reduce(p.size(), threads, C{0.0, V::Zero(), V::Zero()}, [&](C& acc, std::size_t i) {
    acc.W += w[i];
    acc.ps += w[i] * p.src.col(i);
    acc.qs += w[i] * p.tgt.col(i);
  });
  const V ps = c.ps / c.W, qs = c.qs / c.W;
  const M Hc = reduce(p.size(), threads, M(M::Zero()), [&](M& acc, std::size_t i) {
    acc.noalias() += (w[i] * (p.src.col(i) - ps)) * (p.tgt.col(i) - qs).transpose();  // sum w p' q'^T
  });
  M R;
  if constexpr (D == 2) {
    const double th = std::atan2(Hc(0, 1) - Hc(1, 0), Hc(0, 0) + Hc(1, 1));
    const double cs = std::cos(th), sn = std::sin(th);
    R << cs, -sn, sn, cs;
  } else {
    // H = U S V^T (numpy's Vt is V^T): R = V D U^T maximises tr(R H); invariant to the joint
    // sign choices of the singular vector pairs
    Eigen::JacobiSVD<M> svd(Hc, Eigen::ComputeFullU | Eigen::ComputeFullV);
    const M U = svd.matrixU(), Vm = svd.matrixV();
    M Dm = M::Identity();
    const double det = (Vm * U.transpose()).determinant();
    Dm(2, 2) = det > 0.0 ? 1.0 : (det < 0.0 ? -1.0 : 1.0);  // np.sign(det) or 1.0
    R = Vm * Dm * U.transpose();
  }
  typename Se<D>::Pose T = Se<D>::Pose::Identity();
  T.template topLeftCorner<D, D>() = R;
  T.template topRightCorner<D, 1>() = qs - R * ps;
  return T;
}

// point_to_point.PointToPoint.geometry_hessian: the point-to-plane Hessian of the pairs with
// every weighted pair counted once (Gelfand et al., 3DIM 2003: the metric's own never looks weak).
template <int D>
typename Se<D>::Hess point_geometry(const Pairs<D>& p, const std::vector<double>& w, int threads) {
  typename Se<D>::Hess H;
  typename Se<D>::Twist g;
  normal_system<D>(p, w, nullptr, true, H, g, threads);
  return H;
}

// The step of a variant (solvers.*.step); nothing when the system is singular.
template <int D>
std::optional<typename Se<D>::Pose> step(Variant v, const Pairs<D>& p, const std::vector<double>& w,
                                         const StepPrior<D>& prior, const std::vector<double>& r,
                                         const double* degeneracy_threshold, int threads) {
  using S = Se<D>;
  typename S::Hess H;
  typename S::Twist g;
  Truncation<D> tr;
  const bool truncate = degeneracy_threshold != nullptr && p.size() > 0;  // Truncation.for_pairs
  if (truncate) {
    tr.threshold = *degeneracy_threshold;
    tr.rotation_scale = rotation_scales<D>(p.src);
  }
  if (v == Variant::PointToPoint) {
    if (degeneracy_threshold != nullptr && p.has_normals()) {
      const typename S::Hess Hg = point_geometry<D>(p, w, threads);
      const auto L = rotation_scales<D>(p.src);
      if (has_weak_direction<D>(Hg, *degeneracy_threshold, L)) {
        // a weak scene: the Gauss-Newton step of the same cost, restricted to what it constrains
        point_system<D>(p, w, H, g, threads);
        Truncation<D> t2;
        t2.threshold = *degeneracy_threshold;
        t2.rotation_scale = L;
        t2.geometry = [Hg]() { return Hg; };
        t2.always_geometry = true;
        return solve_increment<D>(H, g, prior, &t2);
      }
    }
    if (!prior) return procrustes<D>(p, w, threads);
    // the closed form has no room for a prior: the Gauss-Newton step of the same cost
    point_system<D>(p, w, H, g, threads);
    return solve_increment<D>(H, g, prior, truncate ? &tr : nullptr);
  }
  if (v == Variant::PointToNormal) {
    normal_system<D>(p, w, &r, false, H, g, threads);
    if (truncate)  // the pairs' own constraint, every kept pair counted once
      tr.geometry = [&p, &w, &r, threads]() {
        typename S::Hess Hg;
        typename S::Twist gg;
        normal_system<D>(p, w, &r, true, Hg, gg, threads);
        return Hg;
      };
  } else {
    gicp_system<D>(p, w, false, H, g, threads);
    if (truncate)
      tr.geometry = [&p, &w, threads]() {
        typename S::Hess Hg;
        typename S::Twist gg;
        gicp_system<D>(p, w, true, Hg, gg, threads);
        return Hg;
      };
  }
  return solve_increment<D>(H, g, prior, truncate ? &tr : nullptr);
}

}  // namespace regcore
