// SE(2) / SE(3) exponential and logarithm, exactly as registration/lie.py computes them (same
// branches, same small-angle thresholds), so that the compiled loop's poses follow the numpy
// loop's to rounding. Twists list the translation first: (x, y, theta), (x, y, z, rx, ry, rz).
// Formulas: Barfoot, State Estimation for Robotics (2017), eqs. 7.85-7.95 (SE(3)); the planar
// special case for SE(2) (Eade, Lie Groups for 2D and 3D Transformations, 2013).
#pragma once

#include <Eigen/Dense>
#include <cmath>

namespace regcore {

// The fixed-size types of one spatial dimension D (2 or 3): pose (D+1)x(D+1), twist of K = dof.
template <int D>
struct Se {
  static constexpr int K = D == 2 ? 3 : 6;
  using Pose = Eigen::Matrix<double, D + 1, D + 1>;
  using Rot = Eigen::Matrix<double, D, D>;
  using Vec = Eigen::Matrix<double, D, 1>;
  using Twist = Eigen::Matrix<double, K, 1>;
  using Hess = Eigen::Matrix<double, K, K>;
};

namespace lie {

constexpr double kSmallSe2 = 1e-10;  // lie._SMALL
constexpr double kSmallSo3 = 1e-8;   // lie._so3_exp / _so3_log

// exp_se2: t = V(theta) (x, y) with V = [[a, -b], [b, a]], a = sin/theta, b = (1 - cos)/theta
// (Taylor terms below |theta| < 1e-10).
inline Eigen::Matrix3d exp_se2(double x, double y, double th) {
  const double c = std::cos(th), s = std::sin(th);
  double a, b;
  if (std::abs(th) < kSmallSe2) {
    a = 1.0 - th * th / 6.0;
    b = th / 2.0;
  } else {
    a = s / th;
    b = (1.0 - c) / th;
  }
  Eigen::Matrix3d T;
  T << c, -s, a * x - b * y, s, c, b * x + a * y, 0.0, 0.0, 1.0;
  return T;
}

// log_se2: theta by atan2, then V^-1 t in closed form.
inline Eigen::Vector3d log_se2(const Eigen::Matrix3d& T) {
  const double th = std::atan2(T(1, 0), T(0, 0));
  double a, b;
  if (std::abs(th) < kSmallSe2) {
    a = 1.0 - th * th / 6.0;
    b = th / 2.0;
  } else {
    a = std::sin(th) / th;
    b = (1.0 - std::cos(th)) / th;
  }
  const double det = a * a + b * b;
  const double tx = T(0, 2), ty = T(1, 2);
  return Eigen::Vector3d((a * tx + b * ty) / det, (-b * tx + a * ty) / det, th);
}

inline Eigen::Matrix3d skew(const Eigen::Vector3d& w) {
  Eigen::Matrix3d K;
  K << 0.0, -w(2), w(1), w(2), 0.0, -w(0), -w(1), w(0), 0.0;
  return K;
}

// Rodrigues' formula: R and the left Jacobian V of a rotation vector (lie._so3_exp).
inline void so3_exp(const Eigen::Vector3d& w, Eigen::Matrix3d& R, Eigen::Matrix3d& V) {
  const double th = w.norm();
  const Eigen::Matrix3d K = skew(w);
  const Eigen::Matrix3d KK = K * K;
  const Eigen::Matrix3d I = Eigen::Matrix3d::Identity();
  if (th < kSmallSo3) {
    R = I + K + 0.5 * KK;
    V = I + 0.5 * K + KK / 6.0;
    return;
  }
  const double a = std::sin(th) / th;
  const double b = (1.0 - std::cos(th)) / (th * th);
  const double c = (th - std::sin(th)) / (th * th * th);
  R = I + a * K + b * KK;
  V = I + b * K + c * KK;
}

inline Eigen::Matrix4d exp_se3(const Eigen::Matrix<double, 6, 1>& xi) {
  Eigen::Matrix3d R, V;
  so3_exp(xi.tail<3>(), R, V);
  Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
  T.topLeftCorner<3, 3>() = R;
  T.topRightCorner<3, 1>() = V * xi.head<3>();
  return T;
}

// Rotation vector of R (lie._so3_log): the angle by atan2; near pi the axis from the symmetric
// part (R + R^T)/2 - cos(th) I = (1 - cos(th)) a a^T, its sign from vee(R - R^T) = 2 sin(th) a.
inline Eigen::Vector3d so3_log(const Eigen::Matrix3d& R) {
  const Eigen::Vector3d v(R(2, 1) - R(1, 2), R(0, 2) - R(2, 0), R(1, 0) - R(0, 1));
  const double s2 = v.norm();
  const double c = (R.trace() - 1.0) / 2.0;
  const double th = std::atan2(s2 / 2.0, c);
  if (th < kSmallSo3) return 0.5 * v;
  if (c > -0.9) return th * v / s2;
  const Eigen::Matrix3d B = 0.5 * (R + R.transpose()) - c * Eigen::Matrix3d::Identity();
  int k = 0;
  for (int i = 1; i < 3; ++i)
    if (B(i, i) > B(k, k)) k = i;  // np.argmax: the first of equal maxima
  Eigen::Vector3d a = B.row(k).transpose() / B.row(k).norm();
  if (a.dot(v) < 0.0) a = -a;
  return th * a;
}

inline Eigen::Matrix<double, 6, 1> log_se3(const Eigen::Matrix4d& T) {
  const Eigen::Vector3d w = so3_log(T.topLeftCorner<3, 3>());
  Eigen::Matrix3d R, V;
  so3_exp(w, R, V);
  Eigen::Matrix<double, 6, 1> xi;
  xi.head<3>() = V.partialPivLu().solve(Eigen::Vector3d(T.topRightCorner<3, 1>()));  // np.linalg.solve: LU
  xi.tail<3>() = w;
  return xi;
}

// exp / log of either dimension (lie.exp, lie.log).
template <int D>
typename Se<D>::Pose exp(const typename Se<D>::Twist& xi) {
  if constexpr (D == 2) {
    return exp_se2(xi(0), xi(1), xi(2));
  } else {
    return exp_se3(xi);
  }
}

template <int D>
typename Se<D>::Twist log(const typename Se<D>::Pose& T) {
  if constexpr (D == 2) {
    return log_se2(T);
  } else {
    return log_se3(T);
  }
}

// The rigid inverse [R^T, -R^T t] (lie.inverse).
template <int D>
typename Se<D>::Pose inverse(const typename Se<D>::Pose& T) {
  typename Se<D>::Pose out = Se<D>::Pose::Identity();
  out.template topLeftCorner<D, D>() = T.template topLeftCorner<D, D>().transpose();
  out.template topRightCorner<D, 1>() =
      -(T.template topLeftCorner<D, D>().transpose() * T.template topRightCorner<D, 1>());
  return out;
}

// Translation norm (m) and rotation angle (rad) of an increment (criteria.step_sizes): 2D by
// hypot / atan2, 3D the geodesic angle atan2(|vee(R - R^T)| / 2, (tr R - 1) / 2) (lie.rotation_angle).
template <int D>
void step_sizes(const typename Se<D>::Pose& dT, double& st, double& sr) {
  if constexpr (D == 2) {
    st = std::hypot(dT(0, 2), dT(1, 2));
    sr = std::abs(std::atan2(dT(1, 0), dT(0, 0)));
  } else {
    st = std::sqrt(dT(0, 3) * dT(0, 3) + dT(1, 3) * dT(1, 3) + dT(2, 3) * dT(2, 3));
    const double a = dT(2, 1) - dT(1, 2), b = dT(0, 2) - dT(2, 0), c = dT(1, 0) - dT(0, 1);
    const double s = 0.5 * std::sqrt(a * a + b * b + c * c);
    sr = std::atan2(s, (dT(0, 0) + dT(1, 1) + dT(2, 2) - 1.0) / 2.0);
  }
}

}  // namespace lie
}  // namespace regcore
