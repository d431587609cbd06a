// The scene profile of one cloud (registration/scene/profile.py, whose numpy code is the reference):
// spacing, extent, radius, range growth, noise, line share and self-occlusion, in one call. Binding:
// _core.scene_profile.
//
// The same statistics as the numpy code, computed in the same way: the even sample of
// np.linspace(0, n - 1, SAMPLE).astype(int64); the k nearest neighbours of each sampled point among
// all points (kdtree.hpp: sorted by (d2, index)); the covariance of a neighbourhood about its mean
// (two passes, as numpy), its eigenvalues by Jacobi's method (jacobi3.hpp, within ~1e-12 of
// LAPACK's) or in closed form in 2D; quantiles with numpy's linear interpolation; the direction
// cells of the self-occlusion test on the cube map of the profile's docstring. Equality with numpy:
// to rounding, except where the k-th neighbour ties in distance with the next (the neighbourhood
// may then differ by one point) -- tests/test_scene.py.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <unordered_map>
#include <vector>

#include <Eigen/Core>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>
#include <utility>

#include "jacobi3.hpp"
#include "kdtree.hpp"

namespace nb = nanobind;

namespace regcore {
namespace scene {

struct Options {
  std::size_t sample = 2048;
  int noise_k = 20;     // 3D plane fits
  int noise_k_2d = 7;   // 2D line fits
  int shape_k = 7;      // line-like or surface-like
  double surface_ratio = 0.1;
  double occlusion_margin = 3.0;
  bool occlusion = true;  // false: an ordered 2D scan (not measured)
  bool beams = false;     // an ordered scan: neighbours in beam order (profile._beam_neighbours), no tree
  std::size_t fit_sample = 128;  // the range fit takes every (sample / fit_sample)-th sampled point
  std::size_t occlusion_sample = 2048;  // points the self-occlusion test takes
};

struct Profile {
  double spacing = 0, spacing_p90 = 0, radius = 0, range_median = 0, range_p90 = 0, angular_spacing = 0;
  double range_growth = 0;
  double noise = 0, line_share = 0, self_occlusion = 0;
  std::vector<double> extent;
  std::size_t sample = 0;
};

// numpy's quantile with linear interpolation ("linear", the default) of v (reordered here): the two
// order statistics around (n - 1) q by nth_element, interpolated as numpy's _lerp does.
inline double quantile(std::vector<double>& v, double q) {
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  const double h = (static_cast<double>(v.size()) - 1.0) * q;
  const std::size_t lo = static_cast<std::size_t>(std::floor(h));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(lo), v.end());
  const double a = v[lo];
  const double b = lo + 1 < v.size() ? *std::min_element(v.begin() + static_cast<std::ptrdiff_t>(lo) + 1, v.end()) : a;
  const double t = h - static_cast<double>(lo), diff = b - a;
  return t >= 0.5 ? b - diff * (1.0 - t) : a + diff * t;
}

// Ascending eigenvalues of the covariance of the first k neighbours nb[0..k) of p (D x D).
template <int D>
void eigenvalues(const double* p, const std::int64_t* nb, int k, double* ev) {
  double mean[D] = {};
  for (int j = 0; j < k; ++j)
    for (int a = 0; a < D; ++a) mean[a] += p[nb[j] * D + a];
  for (int a = 0; a < D; ++a) mean[a] /= k;
  double C[D][D] = {};
  for (int j = 0; j < k; ++j) {
    double d[D];
    for (int a = 0; a < D; ++a) d[a] = p[nb[j] * D + a] - mean[a];
    for (int a = 0; a < D; ++a)
      for (int b = a; b < D; ++b) C[a][b] += d[a] * d[b];
  }
  if (D == 2) {
    const double a = C[0][0] / k, b = C[0][1] / k, c = C[1][1] / k;
    const double half = 0.5 * (a - c), r = std::sqrt(half * half + b * b), mid = 0.5 * (a + c);
    ev[0] = mid - r;
    ev[1] = mid + r;
  } else {
    Eigen::Matrix3d M;
    for (int a = 0; a < 3; ++a)
      for (int b = a; b < 3; ++b) M(a, b) = M(b, a) = C[a][b] / k;
    smallest_eigvec_jacobi(M, ev);
  }
}

// profile._beam_neighbours: the neighbourhood of point i of an ordered scan is the k consecutive
// returns [i - k / 2, i - k / 2 + k) shifted inside the scan, in scan order; its spacing the
// distance to the nearest other return of the window.
template <int D>
void beam_neighbours(const double* p, std::size_t n, const std::vector<std::size_t>& idx, int k,
                     std::vector<std::int64_t>& nb, std::vector<double>& spacing) {
  const std::size_t kk = static_cast<std::size_t>(k);
  for (std::size_t s = 0; s < idx.size(); ++s) {
    const std::size_t i = idx[s];
    const std::size_t lo = std::min(i >= kk / 2 ? i - kk / 2 : 0, n - kk);
    double best = std::numeric_limits<double>::infinity();
    for (std::size_t j = 0; j < kk; ++j) {
      const std::size_t m = lo + j;
      nb[s * kk + j] = static_cast<std::int64_t>(m);
      if (m == i) continue;
      double dd = 0;
      for (int a = 0; a < D; ++a) dd += (p[m * D + a] - p[i * D + a]) * (p[m * D + a] - p[i * D + a]);
      best = std::min(best, dd);
    }
    spacing[s] = std::sqrt(best);
  }
}

// The cube-map direction cell of p (profile._direction_cells): the face of the largest |coordinate|
// (first on ties, as argmax), the other coordinates over it binned by `step` on [-1, 1].
template <int D>
inline std::int64_t cell_of(const double* p, double step, std::int64_t nu) {
  int m = 0;
  for (int a = 1; a < D; ++a)
    if (std::abs(p[a]) > std::abs(p[m])) m = a;
  const double big = std::abs(p[m]) > 0.0 ? std::abs(p[m]) : 1.0;  // a point at the origin itself: any cell
  std::int64_t key = 2 * m + (p[m] < 0 ? 1 : 0);
  for (int a = 0; a < D; ++a) {
    if (a == m) continue;
    std::int64_t i = static_cast<std::int64_t>(std::floor((p[a] / big + 1.0) / step));
    i = std::min(std::max<std::int64_t>(i, 0), nu - 1);
    key = key * nu + i;
  }
  return key;
}

// p: n x D points; origin: the candidate sensor origin (D); tree: a kd-tree of exactly these points
// (its knn is used; the caller's matcher, reused).
// profile._sample: np.linspace(0, n - 1, m).astype(int64) for n > m, else every index.
inline std::vector<std::size_t> even_sample(std::size_t n, std::size_t m) {
  const std::size_t s = std::min(n, m);
  std::vector<std::size_t> idx(s);
  if (n <= m) {
    for (std::size_t i = 0; i < s; ++i) idx[i] = i;
  } else {
    const double step = static_cast<double>(n - 1) / static_cast<double>(s - 1);
    for (std::size_t i = 0; i < s; ++i) idx[i] = static_cast<std::size_t>(static_cast<double>(i) * step);
    idx[s - 1] = n - 1;
  }
  return idx;
}

template <int D>
Profile profile(const double* p, std::size_t n, const double* origin, const AnyKdTree* tree, const Options& opt) {
  Profile out;
  const std::vector<std::size_t> idx = even_sample(n, opt.sample);
  const std::size_t s = idx.size();
  out.sample = s;
  const int k = static_cast<int>(std::min<std::size_t>(
      static_cast<std::size_t>(opt.beams ? opt.noise_k_2d : (D == 3 ? opt.noise_k : opt.noise_k_2d) + 1), n));
  std::vector<double> q(s * D), qo(s * D);  // the sample, and the sample relative to the origin
  for (std::size_t i = 0; i < s; ++i)
    for (int a = 0; a < D; ++a) {
      q[i * D + a] = p[idx[i] * D + a];
      qo[i * D + a] = q[i * D + a] - origin[a];
    }
  std::vector<std::int64_t> nb(s * static_cast<std::size_t>(k));
  std::vector<double> spacing(s), rng(s), resid(s), resid_surface;
  if (opt.beams) {
    beam_neighbours<D>(p, n, idx, k, nb, spacing);
  } else {
    std::vector<double> d2(s * static_cast<std::size_t>(k));
    tree->knn(q.data(), s, k, nb.data(), d2.data(), 1);
    for (std::size_t i = 0; i < s; ++i) spacing[i] = k > 1 ? std::sqrt(d2[i * k + 1]) : 0.0;
  }
  std::size_t lines = 0;
  const int kn = std::min(k, D == 3 ? opt.noise_k : opt.noise_k_2d);
  const int ks = std::min(k, opt.shape_k + 1);
  for (std::size_t i = 0; i < s; ++i) {
    double r2 = 0;
    for (int a = 0; a < D; ++a) r2 += qo[i * D + a] * qo[i * D + a];
    rng[i] = std::sqrt(r2);
    double ev[3];
    eigenvalues<D>(p, &nb[i * k], kn, ev);
    for (int a = 0; a < D; ++a) ev[a] = std::max(ev[a], 0.0);
    resid[i] = std::sqrt(ev[0]);
    if (D == 3) {
      if (ev[1] >= opt.surface_ratio * ev[2]) resid_surface.push_back(resid[i]);
      double es[3];
      eigenvalues<D>(p, &nb[i * k], ks, es);
      for (int a = 0; a < D; ++a) es[a] = std::max(es[a], 0.0);
      if (es[1] < opt.surface_ratio * es[2]) ++lines;
    }
  }
  {
    std::vector<double> tmp(spacing);
    out.spacing = quantile(tmp, 0.5);
    out.spacing_p90 = quantile(tmp, 0.9);
  }
  if (D == 3) {
    const bool enough = static_cast<double>(resid_surface.size()) / static_cast<double>(s) >= 0.1;
    out.noise = quantile(enough ? resid_surface : resid, 0.5);
    out.line_share = static_cast<double>(lines) / static_cast<double>(s);
  } else {
    out.noise = quantile(resid, 0.5);
  }
  // extent and radius
  out.extent.assign(D, 0.0);
  for (int a = 0; a < D; ++a) {
    double lo = p[a], hi = p[a];
    for (std::size_t i = 1; i < n; ++i) {
      lo = std::min(lo, p[i * D + a]);
      hi = std::max(hi, p[i * D + a]);
    }
    out.extent[a] = hi - lo;
  }
  const std::size_t stride = std::max<std::size_t>(1, n / 4096);
  const std::size_t m = (n + stride - 1) / stride;
  double c[D] = {};
  for (std::size_t i = 0; i < n; i += stride)
    for (int a = 0; a < D; ++a) c[a] += p[i * D + a];
  for (int a = 0; a < D; ++a) c[a] /= static_cast<double>(m);
  double ss = 0;
  for (std::size_t i = 0; i < n; i += stride)
    for (int a = 0; a < D; ++a) ss += (p[i * D + a] - c[a]) * (p[i * D + a] - c[a]);
  out.radius = std::sqrt(ss / static_cast<double>(m));
  // ranges, angular spacing, range growth
  {
    std::vector<double> tmp(rng);
    out.range_median = quantile(tmp, 0.5);
    out.range_p90 = quantile(tmp, 0.9);
  }
  std::vector<double> ang;
  ang.reserve(s);
  for (std::size_t i = 0; i < s; ++i) {
    const double x = spacing[i] / rng[i];
    if (std::isfinite(x)) ang.push_back(x);
  }
  out.angular_spacing = ang.empty() ? 0.0 : quantile(ang, 0.5);
  {
    std::vector<double> lx, ly;
    const std::size_t every = std::max<std::size_t>(1, s / opt.fit_sample);
    for (std::size_t i = 0; i < s; i += every)
      if (spacing[i] > 0 && rng[i] > 0 && std::isfinite(spacing[i])) {
        lx.push_back(std::log(rng[i]));
        ly.push_back(std::log(spacing[i]));
      }
    if (lx.size() >= 10) {
      double mx = 0, my = 0;
      for (std::size_t i = 0; i < lx.size(); ++i) mx += lx[i], my += ly[i];
      mx /= static_cast<double>(lx.size());
      my /= static_cast<double>(ly.size());
      double sxx = 0, sxy = 0;
      for (std::size_t i = 0; i < lx.size(); ++i) {
        const double dx = lx[i] - mx;
        sxx += dx * dx;
        sxy += dx * (ly[i] - my);
      }
      out.range_growth = sxx <= 1e-12 ? 0.0 : sxy / sxx;
    }
  }
  // self-occlusion from the frame's origin
  if (opt.occlusion) {
    std::vector<double> ok_ang;
    for (std::size_t i = 0; i < s; ++i) {
      const double x = spacing[i] / std::max(rng[i], 1e-300);
      if (std::isfinite(x) && x > 0) ok_ang.push_back(x);
    }
    if (ok_ang.size() >= 10) {
      const double pi = 3.14159265358979323846;
      const double step = std::min(std::max(quantile(ok_ang, 0.1), 0.01 * pi / 180.0), 5.0 * pi / 180.0);
      const std::int64_t nu = static_cast<std::int64_t>(std::ceil(2.0 / step));
      // the test's own, larger sample, with each point's spacing (its nearest other point)
      const std::vector<std::size_t> oi = even_sample(n, opt.occlusion_sample);
      const std::size_t so = oi.size();
      std::vector<double> qs(so * D), qso(so * D), own(so), orng(so);
      for (std::size_t i = 0; i < so; ++i)
        for (int a = 0; a < D; ++a) {
          qs[i * D + a] = p[oi[i] * D + a];
          qso[i * D + a] = qs[i * D + a] - origin[a];
        }
      {
        std::vector<std::int64_t> nb2(so * 2);
        std::vector<double> d22(so * 2);
        tree->knn(qs.data(), so, 2, nb2.data(), d22.data(), 1);
        for (std::size_t i = 0; i < so; ++i) {
          own[i] = std::sqrt(d22[i * 2 + 1]);
          double r2 = 0;
          for (int a = 0; a < D; ++a) r2 += qso[i * D + a] * qso[i * D + a];
          orng[i] = std::sqrt(r2);
        }
      }
      std::unordered_map<std::int64_t, double> nearest;
      nearest.reserve(2 * so);
      std::vector<std::int64_t> key(so);
      for (std::size_t i = 0; i < so; ++i) {
        key[i] = cell_of<D>(&qso[i * D], step, nu);
        nearest.emplace(key[i], std::numeric_limits<double>::infinity());
      }
      for (std::size_t j = 0; j < n; ++j) {
        double pj[D];
        for (int a = 0; a < D; ++a) pj[a] = p[j * D + a] - origin[a];
        auto it = nearest.find(cell_of<D>(pj, step, nu));
        if (it == nearest.end()) continue;
        double r2 = 0;
        for (int a = 0; a < D; ++a) r2 += pj[a] * pj[a];
        it->second = std::min(it->second, std::sqrt(r2));
      }
      std::size_t hidden = 0, counted = 0;
      for (std::size_t i = 0; i < so; ++i) {
        const double x = own[i] / std::max(orng[i], 1e-300);
        if (!(std::isfinite(x) && x > 0)) continue;
        ++counted;
        if (orng[i] > nearest[key[i]] + opt.occlusion_margin * own[i]) ++hidden;
      }
      out.self_occlusion = counted ? static_cast<double>(hidden) / static_cast<double>(counted) : 0.0;
    }
  }
  return out;
}

}  // namespace scene
}  // namespace regcore

namespace {

using CArray = nb::ndarray<const double, nb::c_contig, nb::device::cpu>;

nb::tuple py_scene_profile(const CArray& points, const CArray& origin, const regcore::AnyKdTree* tree, std::size_t sample,
                           int noise_k, int noise_k_2d, int shape_k, double surface_ratio, double occlusion_margin,
                           bool beams, std::size_t occlusion_sample) {
  if (points.ndim() != 2 || (points.shape(1) != 2 && points.shape(1) != 3))
    throw nb::value_error("points must be an (n, 2) or (n, 3) float64 array");
  const std::size_t n = points.shape(0);
  const int d = static_cast<int>(points.shape(1));
  if (n < 2) throw nb::value_error("scene_profile needs at least 2 points");
  if (origin.ndim() != 1 || origin.shape(0) != static_cast<std::size_t>(d))
    throw nb::value_error("origin must have one coordinate per dimension");
  if (!beams && (tree == nullptr || tree->dim() != d || tree->size() != n))
    throw nb::value_error("tree must index exactly the points (or beams must be true)");
  if (sample < 2) throw nb::value_error("sample must be >= 2");
  regcore::scene::Options opt;
  opt.sample = sample;
  opt.noise_k = noise_k;
  opt.noise_k_2d = noise_k_2d;
  opt.shape_k = shape_k;
  opt.surface_ratio = surface_ratio;
  opt.occlusion_margin = occlusion_margin;
  opt.occlusion = !beams;
  opt.beams = beams;
  opt.occlusion_sample = std::max<std::size_t>(occlusion_sample, 2);
  regcore::scene::Profile pr;
  {
    nb::gil_scoped_release release;
    pr = d == 2 ? regcore::scene::profile<2>(points.data(), n, origin.data(), tree, opt)
                : regcore::scene::profile<3>(points.data(), n, origin.data(), tree, opt);
  }
  nb::tuple extent = d == 2 ? nb::make_tuple(pr.extent[0], pr.extent[1])
                            : nb::make_tuple(pr.extent[0], pr.extent[1], pr.extent[2]);
  return nb::make_tuple(pr.spacing, pr.spacing_p90, extent, pr.radius, pr.range_median, pr.range_p90,
                        pr.angular_spacing, pr.range_growth, pr.noise, pr.line_share, pr.self_occlusion, pr.sample);
}

}  // namespace

void bind_scene(nb::module_& m) {
  m.def("scene_profile", &py_scene_profile, nb::arg("points"), nb::arg("origin"), nb::arg("tree").none(),
        nb::arg("sample"), nb::arg("noise_k"),
        nb::arg("noise_k_2d"), nb::arg("shape_k"), nb::arg("surface_ratio"), nb::arg("occlusion_margin"),
        nb::arg("beams"), nb::arg("occlusion_sample"),
        "The statistics of registration.scene.profile.measure for (n, d) points (n >= 2) seen from origin (d,): "
        "(spacing, spacing_p90, extent, radius, range_median, range_p90, angular_spacing, range_growth, noise, "
        "line_share, self_occlusion, sample). tree: a KdTree of exactly those points (None with beams: an ordered "
        "scan, whose neighbours are its consecutive returns).");
}
