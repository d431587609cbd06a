// The IRLS weights w(r) = psi(r) / r of the robust kernels and their MAD scale, exactly as
// registration/weighting/kernels/*.py and weighting/scale.py compute them (Zhang, Parameter
// estimation techniques, IVC 1997, table 1; Babin et al., ICRA 2019). c is the kernel scale in
// residual units.
#pragma once

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

namespace regcore {

enum class Kernel { None, Huber, Cauchy, GemanMcClure, Tukey, Welsch, Fair };

// 1 / Phi^-1(3/4): the MAD as a consistent estimate of a Gaussian sigma (weighting.scale._MAD_TO_SIGMA)
constexpr double kMadToSigma = 1.482602218505602;

inline Kernel kernel_from_name(const std::string& name) {
  if (name == "none") return Kernel::None;
  if (name == "huber") return Kernel::Huber;
  if (name == "cauchy") return Kernel::Cauchy;
  if (name == "geman_mcclure") return Kernel::GemanMcClure;
  if (name == "tukey") return Kernel::Tukey;
  if (name == "welsch") return Kernel::Welsch;
  if (name == "fair") return Kernel::Fair;
  throw std::invalid_argument("unknown kernel '" + name + "'");
}

// The tuning constant k of c = k sigma (Kernel.tuning; 1 for "none", which has no scale). The
// 95 %-efficiency constants of Zhang 1997; Geman-McClure's 2.0 is the package's own choice.
inline double kernel_tuning(Kernel k) {
  switch (k) {
    case Kernel::Huber: return 1.345;
    case Kernel::Cauchy: return 2.3849;
    case Kernel::GemanMcClure: return 2.0;
    case Kernel::Tukey: return 4.6851;
    case Kernel::Welsch: return 2.9846;
    case Kernel::Fair: return 1.3998;
    default: return 1.0;
  }
}

// w(r; c), the same expressions (and evaluation order) as the numpy kernels.
inline double kernel_weight(Kernel k, double r, double c) {
  switch (k) {
    case Kernel::Huber: {  // 1 for |r| <= c, else c / |r|
      const double a = std::abs(r);
      return a <= c ? 1.0 : c / std::max(a, 1e-300);
    }
    case Kernel::Cauchy: {  // 1 / (1 + (r/c)^2)
      const double u = r / c;
      return 1.0 / (1.0 + u * u);
    }
    case Kernel::GemanMcClure: {  // 1 / (1 + (r/c)^2)^2
      const double u = r / c;
      const double q = 1.0 + u * u;
      return 1.0 / (q * q);
    }
    case Kernel::Tukey: {  // (1 - (r/c)^2)^2 inside c, 0 beyond
      const double u = r / c;
      const double u2 = u * u;
      if (!(u2 < 1.0)) return 0.0;
      const double q = 1.0 - u2;
      return q * q;
    }
    case Kernel::Welsch: {  // exp(-(r/c)^2)
      const double u = r / c;
      return std::exp(-(u * u));
    }
    case Kernel::Fair: return 1.0 / (1.0 + std::abs(r) / c);  // 1 / (1 + |r|/c)
    default: return 1.0;
  }
}

// 1.4826 median(|r|) (weighting.scale.mad_sigma; the median of an even count is the mean of the
// two middle values). scratch is overwritten.
inline double mad_sigma(const std::vector<double>& r, std::vector<double>& scratch) {
  const std::size_t n = r.size();
  if (n == 0) return 0.0;
  scratch.resize(n);
  for (std::size_t i = 0; i < n; ++i) scratch[i] = std::abs(r[i]);
  const std::size_t m = n / 2;
  std::nth_element(scratch.begin(), scratch.begin() + m, scratch.end());
  double med = scratch[m];
  if (n % 2 == 0) {
    // the (m-1)-th smallest is the largest of the elements left of the m-th
    const double lo = *std::max_element(scratch.begin(), scratch.begin() + m);
    med = 0.5 * (lo + med);
  }
  return kMadToSigma * med;
}

}  // namespace regcore
