// Projective correspondences (Blais & Levine, PAMI 1995; Rusinkiewicz & Levoy, "Efficient variants
// of the ICP algorithm", 3DIM 2001, "projection"): a query point is projected into the target
// scan's sensor geometry and matched to the nearest target point among a fixed window of
// beams / pixels around its projection. O(N * window) per iteration, no tree.
//
// The numpy matchers (registration/correspondences/projective.py) are the reference and build
// the geometry (the beam table, the range image); these classes take their arrays and only
// redo match(). Every step reproduces numpy's arithmetic in numpy's order, so that the loop on
// the compiled core pairs the same points as the numpy loop:
//  * the candidates in the Python order (window offsets, row-major pixel neighbourhood);
//  * the squared distances summed the way numpy's einsum sums them (see sq_dist);
//  * np.argmin's tie rule (the first minimum wins);
//  * numpy's integer semantics: float -> int64 casts, wrapping adds, floor modulo;
//  * np.rint as std::rint in the default rounding mode (half to even; nearbyint gives the same
//    value but saves and restores the floating-point flags, three times slower);
//  * the trigonometry by numpy's own arctan2 / arcsin loops where the Python side hands them over
//    (NumpyLoop): on an AVX-512 machine numpy evaluates them with SVML, which differs from the C
//    library in the last bit for ~7% of the arguments. Without them (numpy's private
//    ufunc._get_strided_loop missing) the C library's are used, and a query whose scaled bearing
//    lies within about one ulp of a half-way point between two beams may get the other beam.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

#include "matcher.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kPi = 3.141592653589793;  // np.pi
constexpr double kTwoPi = 2.0 * kPi;       // the projective.py "2.0 * np.pi", exact doubling

// Below this many queries one thread: two threads match 1.7-2x faster from ~1000 queries when both
// cores are free, but starting a team costs ~50 us (and far more when the cores are busy), which
// a 180- or 1081-beam scan (10-40 us a match) cannot win back. Measured on 2 shared cores.
constexpr std::size_t kParallelMin = 2048;

// numpy's float64 -> int64 cast (astype) on x86-64: the CPU's truncating conversion, which gives
// INT64_MIN for NaN and out-of-range values (in C++ that cast would be undefined behaviour).
inline std::int64_t np_int64(double x) {
  if (!(x >= -9223372036854775808.0 && x < 9223372036854775808.0)) return std::numeric_limits<std::int64_t>::min();
  return static_cast<std::int64_t>(x);
}

// numpy int64 addition: wraps around (two's complement), no overflow trap
inline std::int64_t np_add(std::int64_t a, std::int64_t b) {
  return static_cast<std::int64_t>(static_cast<std::uint64_t>(a) + static_cast<std::uint64_t>(b));
}

// numpy int64 % with a positive divisor: Python's floor modulo, in [0, m)
inline std::int64_t np_floor_mod(std::int64_t a, std::int64_t m) {
  // a window around a beam on the table steps at most one turn out of [0, m): a compare instead of
  // a 64-bit division, which cost a third of the whole match (measured)
  if (a >= 0) return a < m ? a : (a - m < m ? a - m : a % m);
  if (a >= -m) return a + m;
  const std::int64_t r = a % m;
  return r < 0 ? r + m : r;
}

// np.mod on float64 (npy_divmod's remainder): fmod, then moved into the divisor's sign; with b > 0
// a tiny negative a gives a + b, which may round to b itself (the beam table wraps it).
inline double np_mod(double a, double b) {
  // fmod is exact, and so is its value for |a| < 2b (b > 0) by a subtraction of b (Sterbenz: b <= |a| < 2b):
  // the libm call, the costliest step of a 2D query after atan2, is left for the other cases
  double mod;
  if (b > 0.0 && std::fabs(a) < b) {
    mod = a;
  } else if (b > 0.0 && std::fabs(a) < 2.0 * b) {
    mod = a > 0.0 ? a - b : a + b;
  } else {
    mod = std::fmod(a, b);
  }
  if (mod != 0.0) {
    if ((b < 0) != (mod < 0)) mod += b;
  } else {
    mod = std::copysign(0.0, b);
  }
  return mod;
}

// np.maximum(a, b) and np.clip: NaN propagates
inline double np_maximum(double a, double b) { return (a >= b || std::isnan(a)) ? a : b; }
inline double np_clip(double x, double lo, double hi) {
  if (std::isnan(x)) return x;
  return x < lo ? lo : (x > hi ? hi : x);
}

// The squared distance as nearest_candidate's einsum("ijk,ijk->ij") computes it: numpy loads the
// k products into one SIMD vector and adds its halves, which for 3 terms is (x^2 + z^2) + y^2, for
// 2 terms x^2 + y^2. The plain order differs in the last bit for ~25% of the 3D pairs (measured
// on numpy 2.4 with its SSE, AVX2 and AVX-512 kernels: the same order in all three).
template <int D>
inline double sq_dist(const double* p, const double* q) {
  if constexpr (D == 2) {
    const double dx = p[0] - q[0], dy = p[1] - q[1];
    return dx * dx + dy * dy;
  } else {
    const double dx = p[0] - q[0], dy = p[1] - q[1], dz = p[2] - q[2];
    return (dx * dx + dz * dz) + dy * dy;
  }
}

// Streaming np.argmin over the candidate slots of one query, then nearest_candidate's gate. A slot
// without candidate (-1) counts as +inf; when every slot is +inf numpy's argmin picks slot 0, whose
// index is kept even without a candidate (it is then -1) -- and also when the query is infinitely
// far (dist +inf, kept when there is no gate), exactly as the numpy code does. Among equal
// distances the first slot wins (argmin's rule). A NaN distance (a NaN query) is argmin's answer
// wherever it stands, and NaN fails the gate: such a query gets inf / -1. Written without branches
// on the distances (selects), which are unpredictable.
template <int D>
struct Nearest {
  const double* pts;
  const double* q;
  double best = 0.0;
  std::int64_t best_idx = -1;
  bool first = true, nan = false;

  void add(std::int64_t c) {
    const double v0 = sq_dist<D>(pts + D * (c >= 0 ? c : 0), q);
    const double v = c >= 0 ? v0 : kInf;
    nan |= (v != v);
    const bool take = first || v < best;
    best = take ? v : best;
    best_idx = take ? c : best_idx;
    first = false;
  }

  void finish(double bound, double* dist, std::int64_t* idx) const {
    const double d = std::sqrt(best);
    if (!nan && d <= bound) {
      *dist = d;
      *idx = best_idx;
    } else {
      *dist = kInf;
      *idx = -1;
    }
  }
};

// One of numpy's float64 ufunc inner loops (arctan2: 2 inputs, arcsin: 1), taken from the capsule
// that numpy.ufunc._resolve_dtypes_and_context / _get_strided_loop fill ("numpy_1.24_ufunc_call_info",
// layout documented in _get_strided_loop's docstring; underscored, i.e. numpy's low-level access).
// The loop is a plain C function that needs no GIL (refused if numpy says otherwise); numpy's
// context and auxdata stay owned by the capsule, which this object keeps alive. Where numpy lacks
// these methods, or names the capsule otherwise (a layout change), the C library is used instead.
class NumpyLoop {
 public:
  using Fn = int (*)(void* context, char* const* data, const std::intptr_t* dims, const std::intptr_t* strides,
                     void* auxdata);

  NumpyLoop() = default;

  // numpy.<name>'s float64 loop (nin = 1 or 2 inputs, one output), or an inactive loop
  static NumpyLoop of(const char* name, int nin) {
    try {
      nb::module_ np = nb::module_::import_("numpy");
      nb::object ufunc = np.attr(name);
      if (nb::cast<int>(ufunc.attr("nin")) != nin || nb::cast<int>(ufunc.attr("nout")) != 1) return {};
      nb::object f64 = np.attr("dtype")("float64");
      nb::object step = nb::int_(sizeof(double));
      nb::tuple dtypes = nin == 2 ? nb::make_tuple(f64, f64, f64) : nb::make_tuple(f64, f64);
      nb::tuple strides = nin == 2 ? nb::make_tuple(step, step, step) : nb::make_tuple(step, step);
      nb::object info = nb::tuple(ufunc.attr("_resolve_dtypes_and_context")(dtypes))[1];
      ufunc.attr("_get_strided_loop")(info, "fixed_strides"_a = strides);
      return NumpyLoop(info);
    } catch (const nb::python_error&) {  // no such method (another numpy): the C library's
      return {};
    } catch (const nb::cast_error&) {
      return {};
    }
  }

  explicit NumpyLoop(nb::handle capsule) {
    struct CallInfo {
      Fn strided_loop;
      void* context;
      void* auxdata;
      unsigned char requires_pyapi;
      unsigned char no_floatingpoint_errors;
    };
    void* p = PyCapsule_GetPointer(capsule.ptr(), "numpy_1.24_ufunc_call_info");
    if (p == nullptr) {
      PyErr_Clear();
      return;
    }
    const auto* info = static_cast<const CallInfo*>(p);
    if (info->strided_loop == nullptr || info->requires_pyapi) return;
    fn_ = info->strided_loop;
    context_ = info->context;
    auxdata_ = info->auxdata;
    keep_ = nb::borrow(capsule);
  }

  bool active() const { return fn_ != nullptr; }

  // out[i] = f(a[i]) or f(a[i], b[i]) over n contiguous values
  void operator()(const double* a, const double* b, double* out, std::size_t n) const {
    char* data[3] = {const_cast<char*>(reinterpret_cast<const char*>(a)),
                     const_cast<char*>(reinterpret_cast<const char*>(b)), reinterpret_cast<char*>(out)};
    if (b == nullptr) data[1] = data[2];
    const std::intptr_t dims[1] = {static_cast<std::intptr_t>(n)};
    const std::intptr_t strides[3] = {sizeof(double), sizeof(double), sizeof(double)};
    fn_(context_, data, dims, strides, auxdata_);
  }

 private:
  Fn fn_ = nullptr;
  void* context_ = nullptr;
  void* auxdata_ = nullptr;
  nb::object keep_;
};

// numpy's arctan2 (y, x) / arcsin where given, else the C library's
void atan2_block(const NumpyLoop& f, const double* y, const double* x, double* out, std::size_t n) {
  if (f.active()) {
    f(y, x, out, n);
  } else {
    for (std::size_t i = 0; i < n; ++i) out[i] = std::atan2(y[i], x[i]);
  }
}
void asin_block(const NumpyLoop& f, const double* s, double* out, std::size_t n) {
  if (f.active()) {
    f(s, nullptr, out, n);
  } else {
    for (std::size_t i = 0; i < n; ++i) out[i] = std::asin(s[i]);
  }
}

// queries are projected in blocks, so that the trigonometry runs as one (vectorised) numpy loop
constexpr std::size_t kBlock = 256;

int team_size(int threads, std::size_t n) {
#ifdef _OPENMP
  if (n < kParallelMin) return 1;
  return threads > 0 ? threads : omp_get_max_threads();
#else
  (void)threads;
  (void)n;
  return 1;
#endif
}

// The 2D beam matcher: ProjectiveMatcher.match.
class BeamMatcher final : public regcore::Matcher {
 public:
  BeamMatcher(std::vector<double> points, double ox, double oy, double angle_min, double sign, double inc,
              std::vector<std::int64_t> table, std::vector<std::int64_t> offsets, NumpyLoop atan2)
      : pts_(std::move(points)), ox_(ox), oy_(oy), angle_min_(angle_min), sign_(sign), inc_(inc),
        table_(std::move(table)), offsets_(std::move(offsets)), atan2_(std::move(atan2)) {}

  // not copyable: the numpy loops' capsules are Python objects, touched only with the GIL held
  BeamMatcher(const BeamMatcher&) = delete;
  BeamMatcher& operator=(const BeamMatcher&) = delete;

  int dim() const override { return 2; }
  std::size_t size() const override { return pts_.size() / 2; }
  bool numpy_trig() const { return atan2_.active(); }

  void match(const double* query, std::size_t n, double max_dist, double* dist, std::int64_t* idx,
             const std::int64_t* /*prev: no search to shorten*/, int threads) const override {
    const auto n_circle = static_cast<std::int64_t>(table_.size());
    const auto n_blocks = static_cast<std::int64_t>((n + kBlock - 1) / kBlock);
#pragma omp parallel for schedule(static) num_threads(team_size(threads, n))
    for (std::int64_t b = 0; b < n_blocks; ++b) {
      const std::size_t i0 = static_cast<std::size_t>(b) * kBlock, len = std::min(kBlock, n - i0);
      double rx[kBlock], ry[kBlock], th[kBlock];
      for (std::size_t k = 0; k < len; ++k) {
        rx[k] = query[2 * (i0 + k)] - ox_;
        ry[k] = query[2 * (i0 + k) + 1] - oy_;
      }
      atan2_block(atan2_, ry, rx, th, len);
      for (std::size_t k = 0; k < len; ++k) {
        const std::size_t i = i0 + k;
        // the bearing in the target sensor frame, counted from beam 0 in the sweep's direction,
        // on [0, 2 pi]; its nearest beam on the full-circle table (which wraps at +-pi)
        const double bearing = np_mod(sign_ * (th[k] - angle_min_), kTwoPi);
        const std::int64_t beam = np_int64(std::rint(bearing / inc_));
        Nearest<2> best{pts_.data(), query + 2 * i};
        for (const std::int64_t o : offsets_) best.add(table_[np_floor_mod(np_add(beam, o), n_circle)]);
        best.finish(max_dist, dist + i, idx + i);
      }
    }
  }

 private:
  std::vector<double> pts_;  // M x 2, target frame
  double ox_, oy_;           // the target sensor in the target frame
  double angle_min_, sign_, inc_;
  std::vector<std::int64_t> table_;    // beam -> point index over the whole circle (-1: no return)
  std::vector<std::int64_t> offsets_;  // beams searched around the projected one, in Python's order
  NumpyLoop atan2_;
};

// The 3D range-image matcher: SphericalProjectiveMatcher.match (Behley & Stachniss, RSS 2018).
class RangeImageMatcher final : public regcore::Matcher {
 public:
  RangeImageMatcher(std::vector<double> points, const double* origin, std::vector<std::int64_t> table,
                    std::int64_t rows, std::int64_t cols, double el_min, double el_scale,
                    std::vector<std::int64_t> dr, std::vector<std::int64_t> dc, NumpyLoop atan2, NumpyLoop asin)
      : pts_(std::move(points)), origin_{origin[0], origin[1], origin[2]}, table_(std::move(table)), rows_(rows),
        cols_(cols), el_min_(el_min), el_scale_(el_scale), dr_(std::move(dr)), dc_(std::move(dc)),
        atan2_(std::move(atan2)), asin_(std::move(asin)) {}

  RangeImageMatcher(const RangeImageMatcher&) = delete;
  RangeImageMatcher& operator=(const RangeImageMatcher&) = delete;

  int dim() const override { return 3; }
  std::size_t size() const override { return pts_.size() / 3; }
  bool numpy_trig() const { return atan2_.active() && asin_.active(); }

  void match(const double* query, std::size_t n, double max_dist, double* dist, std::int64_t* idx,
             const std::int64_t* /*prev*/, int threads) const override {
    const std::size_t nc = dr_.size();
    const auto n_blocks = static_cast<std::int64_t>((n + kBlock - 1) / kBlock);
#pragma omp parallel for schedule(static) num_threads(team_size(threads, n))
    for (std::int64_t b = 0; b < n_blocks; ++b) {
      const std::size_t i0 = static_cast<std::size_t>(b) * kBlock, len = std::min(kBlock, n - i0);
      double rx[kBlock], ry[kBlock], s[kBlock], el[kBlock], az[kBlock];
      for (std::size_t k = 0; k < len; ++k) {
        const double* q = query + 3 * (i0 + k);
        rx[k] = q[0] - origin_[0];
        ry[k] = q[1] - origin_[1];
        const double rz = q[2] - origin_[2];
        const double rng = std::sqrt((rx[k] * rx[k] + ry[k] * ry[k]) + rz * rz);  // np.linalg.norm's order
        s[k] = np_clip(rz / np_maximum(rng, 1e-12), -1.0, 1.0);
      }
      asin_block(asin_, s, el, len);
      atan2_block(atan2_, ry, rx, az, len);
      for (std::size_t k = 0; k < len; ++k) {
        const std::size_t i = i0 + k;
        // the pixel: elevation row (beams on row centres), azimuth column over 360 deg
        const std::int64_t r = np_int64(std::rint((el[k] - el_min_) * el_scale_));
        const std::int64_t c = np_int64(std::rint((az[k] + kPi) / kTwoPi * static_cast<double>(cols_)));
        const std::int64_t c0 = np_floor_mod(c, cols_);
        Nearest<3> best{pts_.data(), query + 3 * i};
        // rows beyond the image hold no candidate; columns wrap around
        for (std::size_t j = 0; j < nc; ++j) {
          const std::int64_t rr = np_add(r, dr_[j]);
          const std::int64_t cc = np_floor_mod(np_add(c0, dc_[j]), cols_);
          best.add(rr >= 0 && rr < rows_ ? table_[rr * cols_ + cc] : -1);
        }
        best.finish(max_dist, dist + i, idx + i);
      }
    }
  }

 private:
  std::vector<double> pts_;  // M x 3, target frame
  double origin_[3];
  std::vector<std::int64_t> table_;  // rows x cols, row-major: pixel -> nearest return (-1: none)
  std::int64_t rows_, cols_;
  double el_min_, el_scale_;
  std::vector<std::int64_t> dr_, dc_;  // the neighbourhood, in Python's (row-major meshgrid) order
  NumpyLoop atan2_, asin_;
};

// ------------------------------------------------------------------------------------ binding

using Points = nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using Vec = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Index = nb::ndarray<const std::int64_t, nb::c_contig, nb::device::cpu>;
using Index1 = nb::ndarray<const std::int64_t, nb::ndim<1>, nb::c_contig, nb::device::cpu>;

std::vector<double> copy_points(const Points& p, std::size_t d) {
  if (p.shape(1) != d || p.shape(0) == 0)
    throw nb::value_error(("points must be a non-empty (M, " + std::to_string(d) + ") float64 array").c_str());
  return {p.data(), p.data() + p.size()};
}

std::vector<std::int64_t> copy_table(const std::int64_t* data, std::size_t size, std::int64_t m) {
  std::vector<std::int64_t> out(data, data + size);
  for (const std::int64_t v : out)
    if (v < -1 || v >= m) throw nb::value_error("table entries must be -1 or a target point index");
  if (out.empty()) throw nb::value_error("empty table");
  return out;
}

std::vector<std::int64_t> copy_offsets(const Index1& o, const char* what) {
  if (o.shape(0) == 0) throw nb::value_error((std::string(what) + " must not be empty").c_str());
  return {o.data(), o.data() + o.size()};
}

void check_origin(const Vec& o, std::size_t d) {
  if (o.shape(0) != d) throw nb::value_error(("origin must have " + std::to_string(d) + " values").c_str());
}

// Python's Matcher.match: (dist (N,), idx (N,) int64), GIL released while matching
nb::tuple py_match(const regcore::Matcher& m, const Points& query, std::optional<double> max_distance, int threads) {
  const auto d = static_cast<std::size_t>(m.dim());
  if (query.shape(1) != d)
    throw nb::value_error(("query must be an (N, " + std::to_string(d) + ") float64 array").c_str());
  const std::size_t n = query.shape(0);
  auto* dist = new double[n > 0 ? n : 1];
  nb::capsule own_d(dist, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  auto* idx = new std::int64_t[n > 0 ? n : 1];
  nb::capsule own_i(idx, [](void* p) noexcept { delete[] static_cast<std::int64_t*>(p); });
  {
    nb::gil_scoped_release nogil;
    m.match(query.data(), n, max_distance ? *max_distance : kInf, dist, idx, nullptr, threads);
  }
  return nb::make_tuple(nb::ndarray<nb::numpy, double, nb::ndim<1>>(dist, {n}, own_d),
                        nb::ndarray<nb::numpy, std::int64_t, nb::ndim<1>>(idx, {n}, own_i));
}

constexpr const char* kMatchDoc =
    "match(query, max_distance=None, threads=0) -> (dist, idx)\n\n"
    "The projective match of each query point, as the numpy matcher's ``match``.\n\n"
    "Parameters\n----------\n"
    "query : (N, d) float64 array\n    Query points in the target frame (m).\n"
    "max_distance : float or None\n    Distance gate (m): pairs with ``dist <= max_distance`` are kept.\n"
    "threads : int\n    OpenMP threads (<= 0: the default; small queries run on one thread).\n\n"
    "Returns\n-------\n"
    "dist : (N,) float64 array\n    Distance to the match (m), ``inf`` where none.\n"
    "idx : (N,) int64 array\n    Target index of the match, ``-1`` where none.";

}  // namespace

void bind_projective(nb::module_& m) {
  nb::class_<BeamMatcher, regcore::Matcher>(
      m, "BeamMatcher",
      "Projective matcher of an ordered 2D scan (ProjectiveMatcher's arrays; the numpy class builds them).")
      .def(
          "__init__",
          [](BeamMatcher* self, const Points& points, const Vec& origin, double angle_min, double sign, double inc,
             const Index1& table, const Index1& offsets, bool numpy_trig) {
            check_origin(origin, 2);
            if (!(inc > 0.0) || !std::isfinite(inc)) throw nb::value_error("inc must be a positive angle (rad)");
            if (sign != 1.0 && sign != -1.0) throw nb::value_error("sign must be 1.0 or -1.0");
            auto pts = copy_points(points, 2);
            auto tab = copy_table(table.data(), table.size(), static_cast<std::int64_t>(points.shape(0)));
            new (self) BeamMatcher(std::move(pts), origin.data()[0], origin.data()[1], angle_min, sign, inc,
                                   std::move(tab), copy_offsets(offsets, "offsets"),
                                   numpy_trig ? NumpyLoop::of("arctan2", 2) : NumpyLoop());
          },
          "points"_a, "origin"_a, "angle_min"_a, "sign"_a, "inc"_a, "table"_a, "offsets"_a, "numpy_trig"_a = true,
          "points: (M, 2) target points (target frame, m); origin: (2,) target sensor position; angle_min: "
          "bearing of beam 0 (rad); sign: +1 counter-clockwise sweep, -1 clockwise; inc: |angle increment| (rad); "
          "table: (n_circle,) int64 beam -> point index over the full circle (-1: none); offsets: (C,) int64 "
          "beams searched around the projected beam, in candidate order; numpy_trig: evaluate arctan2 with "
          "numpy's own loop (bit for bit numpy's beams; the C library's where numpy does not offer it).")
      .def("match", &py_match, "query"_a, "max_distance"_a.none() = nb::none(), "threads"_a = 0, kMatchDoc)
      .def_prop_ro("numpy_trig", &BeamMatcher::numpy_trig, "True when numpy's own arctan2 loop is used");

  nb::class_<RangeImageMatcher, regcore::Matcher>(
      m, "RangeImageMatcher",
      "Projective matcher of a 3D scan by spherical projection (SphericalProjectiveMatcher's arrays).")
      .def(
          "__init__",
          [](RangeImageMatcher* self, const Points& points, const Vec& origin, const Index& table, double el_min,
             double el_scale, const Index1& dr, const Index1& dc, bool numpy_trig) {
            check_origin(origin, 3);
            if (table.ndim() != 2 || table.shape(0) == 0 || table.shape(1) == 0)
              throw nb::value_error("table must be a (rows, cols) int64 array");
            if (dr.shape(0) != dc.shape(0)) throw nb::value_error("dr and dc must have the same length");
            auto pts = copy_points(points, 3);
            auto tab = copy_table(table.data(), table.size(), static_cast<std::int64_t>(points.shape(0)));
            new (self) RangeImageMatcher(std::move(pts), origin.data(), std::move(tab),
                                         static_cast<std::int64_t>(table.shape(0)),
                                         static_cast<std::int64_t>(table.shape(1)), el_min, el_scale,
                                         copy_offsets(dr, "dr"), copy_offsets(dc, "dc"),
                                         numpy_trig ? NumpyLoop::of("arctan2", 2) : NumpyLoop(),
                                         numpy_trig ? NumpyLoop::of("arcsin", 1) : NumpyLoop());
          },
          "points"_a, "origin"_a, "table"_a, "el_min"_a, "el_scale"_a, "dr"_a, "dc"_a, "numpy_trig"_a = true,
          "points: (M, 3) target points (target frame, m); origin: (3,) target sensor position; table: (rows, "
          "cols) int64 pixel -> nearest return (-1: none); el_min: elevation of row 0 (rad); el_scale: rows per "
          "radian; dr, dc: (C,) int64 pixel neighbourhood (row, column offsets) in candidate order; numpy_trig: "
          "evaluate arctan2 / arcsin with numpy's own loops (the C library's where numpy does not offer them).")
      .def("match", &py_match, "query"_a, "max_distance"_a.none() = nb::none(), "threads"_a = 0, kMatchDoc)
      .def_prop_ro("numpy_trig", &RangeImageMatcher::numpy_trig,
                   "True when numpy's own arctan2 and arcsin loops are used");
}
