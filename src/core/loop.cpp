// One pyramid level of our loop, exactly as registration/backends/native.py's run_level runs it:
//   associate -> make pairs -> residuals -> IRLS weights -> step (+ priors) -> T = dT T -> check,
// until a criterion stops it (kiss-icp names its steps the same way; small_gicp composes its
// registration of the same stages). The numpy loop is the reference: every stage below names the
// Python function it follows, and the tests (tests/test_core_loop.py) compare the two.
#include <cmath>
#include <cstdint>
#include <cstring>
#include <functional>
#include <limits>
#include <optional>
#include <stdexcept>
#include <string>
#include <tuple>
#include <vector>

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/function.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include "associate.hpp"
#include "kernels.hpp"
#include "lie.hpp"
#include "matcher.hpp"
#include "numpy.hpp"
#include "solve.hpp"

namespace nb = nanobind;

namespace regcore {

namespace {

// registration.types.StopReason's values
enum class Stop { StepSize, Cycle, CostChange, MaxIterations, TooFew, Singular };

const char* stop_name(Stop s) {
  switch (s) {
    case Stop::StepSize: return "step_size";
    case Stop::Cycle: return "cycle";
    case Stop::CostChange: return "cost_change";
    case Stop::MaxIterations: return "max_iterations";
    case Stop::TooFew: return "too_few_correspondences";
    default: return "singular_system";
  }
}

Variant variant_from_name(const std::string& name) {
  if (name == "point_to_point") return Variant::PointToPoint;
  if (name == "point_to_line" || name == "point_to_plane") return Variant::PointToNormal;
  if (name == "gicp") return Variant::Gicp;
  throw std::invalid_argument("unknown variant '" + name + "'");
}

struct LevelOptions {
  Variant variant = Variant::PointToPoint;
  Kernel kernel = Kernel::None;
  std::optional<double> fixed_scale;  // cfg.kernel_scale; none: the MAD scale
  double floor_start = 0.0, floor_end = 0.0;
  int max_iterations = 0;
  AssociationOptions assoc;
  std::optional<double> degeneracy_threshold;  // None: remapping off
  double translation_tolerance = 0.0, rotation_tolerance = 0.0, cost_tolerance = 0.0;
  int threads = 0;
};

// types.IterationRecord without its level
struct Record {
  double cost;
  std::int64_t n_inliers;
  double step_translation, step_rotation;
  std::optional<double> kernel_scale;
};

struct LevelInput {
  const double* src = nullptr;      // n x d
  const double* src_normals = nullptr;
  const double* src_cov = nullptr;  // n x d x d
  std::size_t n = 0;
  const double* tgt = nullptr;      // m x d
  const double* tgt_normals = nullptr;
  const double* tgt_cov = nullptr;
  std::size_t m = 0;
};

template <int D>
struct LevelResult {
  typename Se<D>::Pose T;
  Stop stop = Stop::MaxIterations;
  std::vector<Record> records;
  std::vector<std::int64_t> sel, tidx;  // the last association's pairs
};

// solvers.base.inv_sym: the symmetric 2x2 / 3x3 inverse by the adjugate formula
template <int D>
Eigen::Matrix<double, D, D> inv_sym(const Eigen::Matrix<double, D, D>& C) {
  Eigen::Matrix<double, D, D> out;
  if constexpr (D == 2) {
    const double a = C(0, 0), b = C(0, 1), c = C(1, 1);
    const double det = a * c - b * b;
    out(0, 0) = c / det;
    out(1, 1) = a / det;
    out(0, 1) = out(1, 0) = -b / det;
  } else {
    const double a = C(0, 0), b = C(0, 1), c = C(0, 2), e = C(1, 1), f = C(1, 2), i = C(2, 2);
    const double A = e * i - f * f, B = c * f - b * i, Cc = b * f - c * e;
    const double det = a * A + b * B + c * Cc;
    out(0, 0) = A / det;
    out(1, 1) = (a * i - c * c) / det;
    out(2, 2) = (a * e - b * b) / det;
    out(0, 1) = out(1, 0) = B / det;
    out(0, 2) = out(2, 0) = Cc / det;
    out(1, 2) = out(2, 1) = (b * c - a * f) / det;
  }
  return out;
}

// solvers.base.make_pairs: gather the kept pairs; GICP's per-pair information
// (C_q + R C_p R^T + 1e-9 I)^-1 with the current rotation (Segal et al., RSS 2009), the tiny
// ridge keeping user-supplied exact planes invertible.
template <int D>
void make_pairs(Variant v, const LevelInput& in, const Association& a, const typename Se<D>::Pose& T, Pairs<D>& p,
                int threads) {
  const std::size_t K = a.sel.size();
  p.src.resize(D, static_cast<Eigen::Index>(K));
  p.tgt.resize(D, static_cast<Eigen::Index>(K));
  const bool normals = v != Variant::Gicp && in.tgt_normals != nullptr;
  p.nrm.resize(D, normals ? static_cast<Eigen::Index>(K) : 0);
  const bool gicp = v == Variant::Gicp;
  p.info.resize(gicp ? K : 0);
  const Eigen::Matrix<double, D, D> R = T.template topLeftCorner<D, D>();
  using M = Eigen::Matrix<double, D, D, Eigen::RowMajor>;
  const int nt = K >= kParallelFrom ? thread_count(threads) : 1;
#pragma omp parallel for num_threads(nt) schedule(static) if (nt > 1)
  for (std::ptrdiff_t k = 0; k < static_cast<std::ptrdiff_t>(K); ++k) {
    const std::size_t i = static_cast<std::size_t>(a.sel[k]), j = static_cast<std::size_t>(a.tidx[k]);
    for (int c = 0; c < D; ++c) {
      p.src(c, k) = a.src_t[i * D + c];
      p.tgt(c, k) = in.tgt[j * D + c];
      if (normals) p.nrm(c, k) = in.tgt_normals[j * D + c];
    }
    if (gicp) {
      const Eigen::Map<const M> Ct(in.tgt_cov + j * D * D), Cs(in.src_cov + i * D * D);
      Eigen::Matrix<double, D, D> C = Ct + (R * Cs) * R.transpose();
      C.diagonal().array() += 1e-9;
      p.info[k] = inv_sym<D>(C);
    }
  }
}

// weighting.irls.IRLS: the kernel's weights at its fixed scale, or at the MAD scale
// max(k 1.4826 median|r|, floor, 1e-12) (Bergstrom & Edlund, Comput. Optim. Appl. 2014).
std::optional<double> irls_weights(const LevelOptions& o, const std::vector<double>& r, double floor,
                                   std::vector<double>& w, std::vector<double>& scratch, int threads) {
  const std::size_t n = r.size();
  w.resize(n);
  if (o.kernel == Kernel::None) {
    std::fill(w.begin(), w.end(), 1.0);
    return std::nullopt;
  }
  double c;
  if (o.fixed_scale) {
    c = *o.fixed_scale;
  } else {
    c = std::max(std::max(kernel_tuning(o.kernel) * mad_sigma(r, scratch), floor), 1e-12);
  }
  const int nt = n >= kParallelFrom ? thread_count(threads) : 1;
#pragma omp parallel for num_threads(nt) schedule(static) if (nt > 1)
  for (std::ptrdiff_t i = 0; i < static_cast<std::ptrdiff_t>(n); ++i) w[i] = kernel_weight(o.kernel, r[i], c);
  return c;
}

// icp.criteria.check: step size, then a 2-cycle (the last two increments cancel), then the
// relative cost change; nothing: go on.
template <int D>
std::optional<Stop> check(const typename Se<D>::Pose& dT, const typename Se<D>::Pose* prev_dT, double cost,
                          double prev_cost, const LevelOptions& o, double& st, double& sr) {
  lie::step_sizes<D>(dT, st, sr);
  if (st <= o.translation_tolerance && sr <= o.rotation_tolerance) return Stop::StepSize;
  if (prev_dT != nullptr) {
    const typename Se<D>::Pose both = dT * *prev_dT;
    double ct, cr;
    lie::step_sizes<D>(both, ct, cr);
    if (ct <= o.translation_tolerance && cr <= o.rotation_tolerance) return Stop::Cycle;
  }
  if (std::isfinite(prev_cost) && std::abs(prev_cost - cost) <= o.cost_tolerance * std::max(prev_cost, 1e-300))
    return Stop::CostChange;
  return std::nullopt;
}

// the level: NativeBackend.run_level. after_iteration (with the iteration's index in the level
// and its record) may throw to abort (Ctrl-C).
template <int D>
LevelResult<D> run_level(const Matcher& matcher, const LevelInput& in, typename Se<D>::Pose T, const LevelOptions& o,
                         const PriorTerms<D>* prior, const std::function<void(int, const Record&)>& after_iteration) {
  using S = Se<D>;
  LevelResult<D> out;
  const std::size_t k = static_cast<std::size_t>(S::K);
  double prev_cost = std::numeric_limits<double>::infinity();
  typename S::Pose prev_dT;
  bool have_prev = false;
  Association a;
  Pairs<D> pairs;
  std::vector<double> r, w, scratch;
  const double* thr = o.degeneracy_threshold ? &*o.degeneracy_threshold : nullptr;
  for (int it = 0; it < o.max_iterations; ++it) {
    // associate (distance gate inside the search; normal gate, mutual check, trimming), warm
    // started from the previous iteration's matches
    Eigen::Matrix<double, D + 1, D + 1, Eigen::RowMajor> Trm = T;
    associate(matcher, in.src, in.src_normals, in.n, D, in.tgt, in.tgt_normals, in.m, Trm.data(), o.assoc, a, it > 0);
    if (a.sel.size() < k) {
      out.stop = Stop::TooFew;
      break;
    }
    make_pairs<D>(o.variant, in, a, T, pairs, o.threads);
    // weight (IRLS kernel; the gates and trimming already removed the zero-weight pairs), with the
    // MAD floor annealed by halving each iteration (graduated robustness)
    residuals<D>(o.variant, pairs, r, o.threads);
    const double floor =
        std::max(o.floor_end, o.floor_start * std::pow(0.5, static_cast<double>(out.records.size())));
    const std::optional<double> scale = irls_weights(o, r, floor, w, scratch, o.threads);
    struct Sums {
      double w, wrr;
      Sums& operator+=(const Sums& s) {
        w += s.w;
        wrr += s.wrr;
        return *this;
      }
    };
    const Sums sums = reduce(r.size(), o.threads, Sums{0.0, 0.0}, [&](Sums& acc, std::size_t i) {
      acc.w += w[i];
      acc.wrr += w[i] * (r[i] * r[i]);
    });
    if (sums.w <= 0.0) {
      out.stop = Stop::TooFew;
      break;
    }
    const double cost = sums.wrr / sums.w;
    // solve (the priors evaluated at the pose entering this step)
    StepPrior<D> sp;
    if (prior != nullptr) {
      sp.terms = prior;
      sp.T = &T;
    }
    const std::optional<typename S::Pose> dT = step<D>(o.variant, pairs, w, sp, r, thr, o.threads);
    if (!dT) {
      out.stop = Stop::Singular;
      break;
    }
    T = (*dT * T).eval();
    // check
    double st = 0.0, sr = 0.0;
    const std::optional<Stop> reason = check<D>(*dT, have_prev ? &prev_dT : nullptr, cost, prev_cost, o, st, sr);
    out.records.push_back(Record{cost, static_cast<std::int64_t>(a.sel.size()), st, sr, scale});
    prev_cost = cost;
    prev_dT = *dT;
    have_prev = true;
    if (after_iteration) after_iteration(it, out.records.back());
    if (reason) {
      out.stop = *reason;
      break;
    }
  }
  out.T = T;
  out.sel = std::move(a.sel);
  out.tidx = std::move(a.tidx);
  return out;
}

// ---------------------------------------------------------------- the binding

using Array = nb::ndarray<const double, nb::c_contig, nb::device::cpu>;
using OptArray = std::optional<Array>;

void check_rows(const Array& a, std::size_t rows, std::size_t cols, const char* what, bool square) {
  const bool ok = square ? (a.ndim() == 3 && a.shape(0) == rows && a.shape(1) == cols && a.shape(2) == cols)
                         : (a.ndim() == 2 && a.shape(0) == rows && a.shape(1) == cols);
  if (!ok) throw std::invalid_argument(std::string(what) + " has the wrong shape");
}

template <int D>
nb::tuple run_level_py(const LevelInput& in, const Matcher& matcher, const Array& T0, const LevelOptions& o,
                       double tikhonov, const OptArray& init_inv, const OptArray& prior_inv,
                       const OptArray& prior_information, int level, int first_iteration, const nb::object& progress) {
  using S = Se<D>;
  constexpr int K = S::K;
  if (T0.ndim() != 2 || T0.shape(0) != D + 1 || T0.shape(1) != D + 1) throw std::invalid_argument("T has the wrong shape");
  const typename S::Pose T = Eigen::Map<const Eigen::Matrix<double, D + 1, D + 1, Eigen::RowMajor>>(T0.data());
  // solvers.prior.make_prior: no prior unless a Tikhonov weight or a prior pose
  PriorTerms<D> terms;
  const bool has_prior = tikhonov > 0.0 || prior_inv.has_value();
  if (has_prior) {
    terms.tikhonov = tikhonov;
    if (tikhonov > 0.0) {
      if (!init_inv) throw std::invalid_argument("tikhonov needs init_inv");
      terms.init_inv = Eigen::Map<const Eigen::Matrix<double, D + 1, D + 1, Eigen::RowMajor>>(init_inv->data());
    }
    if (prior_inv) {
      if (!prior_information) throw std::invalid_argument("prior_inv needs prior_information");
      if (prior_information->ndim() != 2 || prior_information->shape(0) != K || prior_information->shape(1) != K)
        throw std::invalid_argument("prior_information has the wrong shape");
      terms.has_pose = true;
      terms.prior_inv = Eigen::Map<const Eigen::Matrix<double, D + 1, D + 1, Eigen::RowMajor>>(prior_inv->data());
      terms.information = Eigen::Map<const Eigen::Matrix<double, K, K, Eigen::RowMajor>>(prior_information->data());
    }
  }
  // once per iteration: the GIL back, Ctrl-C checked (an interrupt aborts the level), progress told
  std::function<void(int, const Record&)> after = [&](int it, const Record& rec) {
    nb::gil_scoped_acquire gil;
    if (PyErr_CheckSignals() != 0) throw nb::python_error();
    if (!progress.is_none()) progress(level, first_iteration + it, rec.cost, rec.n_inliers);
  };
  LevelResult<D> res;
  {
    nb::gil_scoped_release release;
    res = run_level<D>(matcher, in, T, o, has_prior ? &terms : nullptr, after);
  }
  std::vector<double> Tout(static_cast<std::size_t>((D + 1) * (D + 1)));
  Eigen::Map<Eigen::Matrix<double, D + 1, D + 1, Eigen::RowMajor>>(Tout.data()) = res.T;
  nb::list records;
  for (const Record& rec : res.records) {
    nb::object sc = rec.kernel_scale ? nb::cast(*rec.kernel_scale) : nb::none();
    records.append(nb::make_tuple(rec.cost, rec.n_inliers, rec.step_translation, rec.step_rotation, sc));
  }
  const std::size_t K_sel = res.sel.size();
  return nb::make_tuple(to_numpy(std::move(Tout), {D + 1, D + 1}), stop_name(res.stop), records,
                        to_numpy(std::move(res.sel), {K_sel}), to_numpy(std::move(res.tidx), {K_sel}));
}

// _solve_step: one step of a variant on given pairs (the test hook of the solve, beside the
// numpy solver.step): returns dT or None.
template <int D>
nb::object solve_step_py(const std::string& variant, const Array& src, const Array& tgt, const OptArray& normals,
                         const OptArray& info, const Array& w, std::optional<double> thr) {
  Pairs<D> p;
  const std::size_t K = src.shape(0);
  p.src = Eigen::Map<const Eigen::Matrix<double, D, Eigen::Dynamic>>(src.data(), D, static_cast<Eigen::Index>(K));
  p.tgt = Eigen::Map<const Eigen::Matrix<double, D, Eigen::Dynamic>>(tgt.data(), D, static_cast<Eigen::Index>(K));
  if (normals)
    p.nrm = Eigen::Map<const Eigen::Matrix<double, D, Eigen::Dynamic>>(normals->data(), D, static_cast<Eigen::Index>(K));
  if (info) {
    p.info.resize(K);
    for (std::size_t i = 0; i < K; ++i)
      p.info[i] = Eigen::Map<const Eigen::Matrix<double, D, D, Eigen::RowMajor>>(info->data() + i * D * D);
  }
  const Variant v = variant_from_name(variant);
  std::vector<double> wv(w.data(), w.data() + K), r;
  residuals<D>(v, p, r, 1);
  const auto dT = step<D>(v, p, wv, StepPrior<D>{}, r, thr ? &*thr : nullptr, 1);
  if (!dT) return nb::none();
  std::vector<double> out(static_cast<std::size_t>((D + 1) * (D + 1)));
  Eigen::Map<Eigen::Matrix<double, D + 1, D + 1, Eigen::RowMajor>>(out.data()) = *dT;
  return nb::cast(to_numpy(std::move(out), {D + 1, D + 1}));
}

}  // namespace

}  // namespace regcore

void bind_loop(nb::module_& m) {
  using namespace regcore;
  m.def(
      "run_level",
      [](const Array& source, const OptArray& source_normals, const OptArray& source_covariances, const Array& target,
         const OptArray& target_normals, const OptArray& target_covariances, const Matcher& matcher, const Array& T,
         const std::string& variant, const std::string& kernel, std::optional<double> kernel_scale, double floor_start,
         double floor_end, int max_iterations, std::optional<double> max_correspondence_distance,
         std::optional<double> normal_gate_min, bool mutual, double trim_ratio,
         std::optional<double> degeneracy_threshold, double translation_tolerance, double rotation_tolerance,
         double cost_tolerance, double tikhonov, const OptArray& init_inv, const OptArray& prior_inv,
         const OptArray& prior_information, int threads, int level, int first_iteration, nb::object progress) {
        if (source.ndim() != 2 || target.ndim() != 2) throw std::invalid_argument("points must be (n, d) arrays");
        const std::size_t d = source.shape(1);
        if ((d != 2 && d != 3) || target.shape(1) != d) throw std::invalid_argument("points must be 2D or 3D, alike");
        if (matcher.dim() != static_cast<int>(d)) throw std::invalid_argument("the matcher's dimension differs");
        LevelInput in;
        in.src = source.data();
        in.n = source.shape(0);
        in.tgt = target.data();
        in.m = target.shape(0);
        if (matcher.size() != in.m) throw std::invalid_argument("the matcher indexes another target");
        LevelOptions o;
        o.variant = variant_from_name(variant);
        o.kernel = kernel_from_name(kernel);
        o.fixed_scale = kernel_scale;
        o.floor_start = floor_start;
        o.floor_end = floor_end;
        o.max_iterations = max_iterations;
        o.assoc.max_distance = max_correspondence_distance.value_or(std::numeric_limits<double>::infinity());
        o.assoc.normal_gate_min = normal_gate_min.value_or(std::numeric_limits<double>::quiet_NaN());
        o.assoc.mutual = mutual;
        o.assoc.trim_ratio = trim_ratio;
        o.assoc.threads = threads;
        o.degeneracy_threshold = degeneracy_threshold;
        o.translation_tolerance = translation_tolerance;
        o.rotation_tolerance = rotation_tolerance;
        o.cost_tolerance = cost_tolerance;
        o.threads = threads;
        if (source_normals) {
          check_rows(*source_normals, in.n, d, "source_normals", false);
          in.src_normals = source_normals->data();
        }
        if (target_normals) {
          check_rows(*target_normals, in.m, d, "target_normals", false);
          in.tgt_normals = target_normals->data();
        }
        if (o.variant == Variant::PointToNormal && !target_normals)
          throw std::invalid_argument(variant + " needs target normals");
        if (normal_gate_min && (!source_normals || !target_normals))
          throw std::invalid_argument("the normal gate needs both clouds' normals");
        if (o.variant == Variant::Gicp) {
          if (!source_covariances || !target_covariances) throw std::invalid_argument("gicp needs both covariances");
          check_rows(*source_covariances, in.n, d, "source_covariances", true);
          check_rows(*target_covariances, in.m, d, "target_covariances", true);
          in.src_cov = source_covariances->data();
          in.tgt_cov = target_covariances->data();
        }
        if (d == 2)
          return run_level_py<2>(in, matcher, T, o, tikhonov, init_inv, prior_inv, prior_information, level,
                                 first_iteration, progress);
        return run_level_py<3>(in, matcher, T, o, tikhonov, init_inv, prior_inv, prior_information, level,
                               first_iteration, progress);
      },
      nb::arg("source"), nb::arg("source_normals").none(), nb::arg("source_covariances").none(), nb::arg("target"),
      nb::arg("target_normals").none(), nb::arg("target_covariances").none(), nb::arg("matcher"), nb::arg("T"),
      nb::kw_only(), nb::arg("variant"), nb::arg("kernel"), nb::arg("kernel_scale").none(), nb::arg("floor_start"),
      nb::arg("floor_end"), nb::arg("max_iterations"), nb::arg("max_correspondence_distance").none(),
      nb::arg("normal_gate_min").none(), nb::arg("mutual"), nb::arg("trim_ratio"),
      nb::arg("degeneracy_threshold").none(), nb::arg("translation_tolerance"), nb::arg("rotation_tolerance"),
      nb::arg("cost_tolerance"), nb::arg("tikhonov") = 0.0, nb::arg("init_inv").none() = nb::none(),
      nb::arg("prior_inv").none() = nb::none(), nb::arg("prior_information").none() = nb::none(),
      nb::arg("threads") = 0, nb::arg("level") = 0, nb::arg("first_iteration") = 0,
      nb::arg("progress").none() = nb::none(),
      "One pyramid level of our loop (registration.backends.native.NativeBackend.run_level), the GIL released.\n\n"
      "Arrays are C-contiguous float64 in the centred frames: points (n, d), normals (n, d), covariances\n"
      "(n, d, d); T (d+1, d+1) maps the source into the target. normal_gate_min is cos(theta_max) - 1e-12\n"
      "(weighting.gates). The prior's raw terms are solvers.prior.PosePrior's (tikhonov and T_init^-1;\n"
      "T_prior^-1 and its (k, k) information). progress(level, iteration, cost, n_inliers) is called after\n"
      "every iteration; Ctrl-C interrupts the level.\n\n"
      "Returns (T, stop_reason, records, sel, tidx): the final pose, the StopReason value, one\n"
      "(cost, n_inliers, step_translation, step_rotation, kernel_scale or None) per iteration, and the\n"
      "last association's kept source indices and their target indices (int64).");
  m.def(
      "_solve_step",
      [](const std::string& variant, const Array& src, const Array& tgt, const OptArray& normals, const OptArray& info,
         const Array& w, std::optional<double> thr) -> nb::object {
        if (src.ndim() != 2 || (src.shape(1) != 2 && src.shape(1) != 3)) throw std::invalid_argument("src: (K, d)");
        if (src.shape(1) == 2) return solve_step_py<2>(variant, src, tgt, normals, info, w, thr);
        return solve_step_py<3>(variant, src, tgt, normals, info, w, thr);
      },
      nb::arg("variant"), nb::arg("src"), nb::arg("tgt"), nb::arg("normals").none(), nb::arg("info").none(),
      nb::arg("w"), nb::arg("degeneracy_threshold").none(),
      "Test hook: the step of a variant on fixed pairs without a prior (solver.step), or None when singular.");
  nb::dict tuning;
  for (const char* name : {"huber", "cauchy", "geman_mcclure", "tukey", "welsch", "fair"})
    tuning[name] = kernel_tuning(kernel_from_name(name));
  m.attr("KERNEL_TUNING") = tuning;  // the tests compare it with weighting.kernels.KERNELS
}
