// The photometric matcher's two hot loops (see photometric.py and interpolated.py).
//
// shifted_ssd: for each strip of sample points in the left image (its samples already taken, the
// reference), the zero-mean sum of squared differences with the right image sampled at the same
// points moved left along the row by each of the strip's shifts (the disparities tried). The
// numpy path samples every shifted strip with cv2.remap (cubic convolution, a = -0.75) into one
// (N, K, P, C) array and reduces it; here a strip sample's four rows are combined once (the
// vertical half of the cubic kernel, over the columns every shift reaches) and each shift only
// takes the horizontal half, and the sums the difference needs (sum v, sum v^2, sum v r) are
// accumulated in double as the samples are made, so nothing of the samples' size is stored.
// The kernel's weights are the exact ones at each position, to 1e-9 px (cv2.remap rounds positions
// to 1/32 px first), so the costs agree with the numpy path to about 1e-4 of their size, not bit
// for bit; the samples are made in float, their sums in double.
//
// ordered_chain: interpolated.ordered_chain's dynamic programme (the longest chain of row
// crossings whose right arc lengths increase and whose disparity changes smoothly), the same
// double arithmetic in the same order, so the chosen chain is the numpy loop's bit for bit.
//
// The GIL is released in both; shifted_ssd splits its strips over ``threads`` threads (each
// strip's costs are computed by one thread alone, so the result does not depend on the count).
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <stdexcept>
#include <thread>
#include <vector>

namespace py = pybind11;

namespace {

#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("fp-contract=off")
#endif

using FloatArray = py::array_t<float, py::array::c_style | py::array::forcecast>;
using DoubleArray = py::array_t<double, py::array::c_style | py::array::forcecast>;
using IndexArray = py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>;

constexpr double kCubicA = -0.75;  // OpenCV's INTER_CUBIC kernel

// The four weights of the cubic convolution kernel at fraction t in [0, 1) past the second tap.
inline void cubic_weights(double t, double w[4]) {
  const double a = kCubicA;
  const double t1 = t + 1.0, u = 1.0 - t, u1 = 2.0 - t;
  w[0] = ((a * t1 - 5.0 * a) * t1 + 8.0 * a) * t1 - 4.0 * a;
  w[1] = ((a + 2.0) * t - (a + 3.0)) * t * t + 1.0;
  w[2] = ((a + 2.0) * u - (a + 3.0)) * u * u + 1.0;
  w[3] = ((a * u1 - 5.0 * a) * u1 + 8.0 * a) * u1 - 4.0 * a;
}

inline std::int64_t clamp_index(std::int64_t i, std::int64_t size) { return i < 0 ? 0 : (i >= size ? size - 1 : i); }

struct SsdJob {
  const float* image;  // H x W x C
  std::int64_t height, width, channels;
  const float* points;   // N x P x 2 (x, y)
  const double* offsets;  // N x P, or null
  const double* shifts;  // N x K
  const float* reference;  // N x P x C
  std::int64_t n, p, k;
  double* out;  // N x K
};

// A cache of the horizontal kernel's weights for the last two fractions seen: the shifts tried
// are mostly 0.5 or 1 px apart, so a sample's positions at all of them take one or two fractions
// (equal to 1e-9 px: the shifts arrive as sums in double).
struct WeightCache {
  double fraction[2] = {-1.0, -1.0};
  float weights[2][4] = {};
  int next = 0;
  const float* get(double t) {
    for (int i = 0; i < 2; ++i) {
      if (std::fabs(t - fraction[i]) <= 1e-9) return weights[i];
    }
    double w[4];
    cubic_weights(t, w);
    const int i = next;
    next ^= 1;
    fraction[i] = t;
    for (int m = 0; m < 4; ++m) weights[i][m] = static_cast<float>(w[m]);
    return weights[i];
  }
};

// On x86-64 also compiled for AVX2 (the column sums eight floats at a time), the CPU picking at load time.
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define SUTUREKIT_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define SUTUREKIT_CLONES
#endif

template <int C>
SUTUREKIT_CLONES void ssd_rows(const SsdJob& job, std::int64_t first, std::int64_t last) {
  const std::int64_t P = job.p, K = job.k, W = job.width;
  std::vector<float> column;  // the strip sample's four rows combined, over the columns its shifts reach: (columns, C)
  std::vector<double> s1(K * C), s2(K), sr(K);
  for (std::int64_t n = first; n < last; ++n) {
    const double* shift = job.shifts + n * K;
    double lowest = shift[0], highest = shift[0];
    for (std::int64_t k = 1; k < K; ++k) {
      lowest = std::min(lowest, shift[k]);
      highest = std::max(highest, shift[k]);
    }
    std::fill(s1.begin(), s1.end(), 0.0);
    std::fill(s2.begin(), s2.end(), 0.0);
    std::fill(sr.begin(), sr.end(), 0.0);
    double r1[C] = {};
    double energy = 0.0;
    WeightCache cache;
    for (std::int64_t p = 0; p < P; ++p) {
      const float* ref = job.reference + (n * P + p) * C;
      for (int c = 0; c < C; ++c) {
        r1[c] += ref[c];
        energy += static_cast<double>(ref[c]) * ref[c];
      }
      const double y = job.points[(n * P + p) * 2 + 1];
      const double x = static_cast<double>(job.points[(n * P + p) * 2]) - (job.offsets ? job.offsets[n * P + p] : 0.0);
      const double fy = std::floor(y);
      double wy[4];
      cubic_weights(y - fy, wy);
      const std::int64_t iy = static_cast<std::int64_t>(fy) - 1;
      const float* rows[4];
      for (int i = 0; i < 4; ++i) rows[i] = job.image + clamp_index(iy + i, job.height) * W * C;
      const std::int64_t c0 = static_cast<std::int64_t>(std::floor(x - highest)) - 1;
      const std::int64_t c1 = static_cast<std::int64_t>(std::floor(x - lowest)) + 2;
      const std::int64_t span = c1 - c0 + 1;
      column.resize(span * C);
      float* dst = column.data();
      const float w0 = static_cast<float>(wy[0]), w1 = static_cast<float>(wy[1]), w2 = static_cast<float>(wy[2]),
                  w3 = static_cast<float>(wy[3]);
      if (c0 >= 0 && c1 < W) {  // inside the image: four contiguous runs (vectorised)
        const float *a = rows[0] + c0 * C, *b = rows[1] + c0 * C, *c = rows[2] + c0 * C, *d = rows[3] + c0 * C;
        for (std::int64_t e = 0; e < span * C; ++e) dst[e] = w0 * a[e] + w1 * b[e] + w2 * c[e] + w3 * d[e];
      } else {  // the edge replicated
        for (std::int64_t j = 0; j < span; ++j) {
          const std::int64_t col = clamp_index(c0 + j, W) * C;
          for (int ch = 0; ch < C; ++ch) {
            dst[j * C + ch] = w0 * rows[0][col + ch] + w1 * rows[1][col + ch] + w2 * rows[2][col + ch] + w3 * rows[3][col + ch];
          }
        }
      }
      for (std::int64_t k = 0; k < K; ++k) {
        const double xs = x - shift[k];
        const double fx = std::floor(xs);
        const float* wx = cache.get(xs - fx);
        const float* src = dst + (static_cast<std::int64_t>(fx) - 1 - c0) * C;
        double squares = 0.0, products = 0.0;
        for (int ch = 0; ch < C; ++ch) {
          const float v = wx[0] * src[ch] + wx[1] * src[C + ch] + wx[2] * src[2 * C + ch] + wx[3] * src[3 * C + ch];
          s1[k * C + ch] += v;
          squares += static_cast<double>(v) * v;
          products += static_cast<double>(v) * ref[ch];
        }
        s2[k] += squares;
        sr[k] += products;
      }
    }
    // sum (v - mean v - r)^2 = sum v^2 - sum_c (sum v_c)^2 / P - 2 sum v r + 2 sum_c mean v_c sum r_c + sum r^2
    for (std::int64_t k = 0; k < K; ++k) {
      double cost = s2[k] - 2.0 * sr[k] + energy;
      for (int ch = 0; ch < C; ++ch) {
        const double total = s1[k * C + ch];
        cost += (2.0 * r1[ch] - total) * total / static_cast<double>(P);
      }
      job.out[n * K + k] = cost;
    }
  }
}

void ssd_rows_any(const SsdJob& job, std::int64_t first, std::int64_t last) {
  switch (job.channels) {
    case 1: return ssd_rows<1>(job, first, last);
    case 2: return ssd_rows<2>(job, first, last);
    case 3: return ssd_rows<3>(job, first, last);
    default: return ssd_rows<4>(job, first, last);
  }
}

py::array_t<double> shifted_ssd(const FloatArray& image, const FloatArray& points, const py::object& offsets_obj,
                                const DoubleArray& shifts, const FloatArray& reference, int threads) {
  if (image.ndim() != 2 && image.ndim() != 3) throw std::invalid_argument("image must be HxW or HxWxC");
  if (points.ndim() != 3 || points.shape(2) != 2) throw std::invalid_argument("points must be (N, P, 2)");
  const std::int64_t N = points.shape(0), P = points.shape(1);
  const std::int64_t C = image.ndim() == 3 ? image.shape(2) : 1;
  if (C < 1 || C > 4) throw std::invalid_argument("image must have 1 to 4 channels");
  if (shifts.ndim() != 2 || shifts.shape(0) != N) throw std::invalid_argument("shifts must be (N, K)");
  const std::int64_t K = shifts.shape(1);
  if (reference.size() != N * P * C) throw std::invalid_argument("reference must be (N, P, C) as the points and the image");
  if (image.shape(0) < 1 || image.shape(1) < 1) throw std::invalid_argument("image is empty");
  // (a default-constructed array_t is an empty array, not a null handle: the flag says whether there are offsets)
  const bool has_offsets = !offsets_obj.is_none();
  DoubleArray offsets;
  if (has_offsets) {
    offsets = DoubleArray::ensure(offsets_obj);
    if (!offsets || offsets.size() != N * P) throw std::invalid_argument("offsets must be (N, P)");
  }
  py::array_t<double> out({N, K});
  SsdJob job{image.data(), image.shape(0), image.shape(1), C, points.data(), has_offsets ? offsets.data() : nullptr,
             shifts.data(), reference.data(), N, P, K, out.mutable_data()};
  if (N == 0 || K == 0 || P == 0) {
    std::fill(out.mutable_data(), out.mutable_data() + N * K, 0.0);
    return out;
  }
  {
    py::gil_scoped_release release;
    const std::int64_t count = std::max<std::int64_t>(1, std::min<std::int64_t>(threads, N / 16 + 1));
    if (count == 1) {
      ssd_rows_any(job, 0, N);
    } else {
      std::vector<std::thread> pool;
      for (std::int64_t t = 1; t < count; ++t) pool.emplace_back(ssd_rows_any, std::cref(job), N * t / count, N * (t + 1) / count);
      ssd_rows_any(job, 0, N / count);
      for (auto& worker : pool) worker.join();
    }
  }
  return out;
}

py::array_t<std::int64_t> ordered_chain(const IndexArray& left_index, const DoubleArray& left_arc, const DoubleArray& right_arc,
                                        const DoubleArray& disparity, const DoubleArray& cost, double max_step, double max_slope,
                                        double reward) {
  const std::int64_t n = left_index.size();
  for (const auto* a : {&left_arc, &right_arc, &disparity, &cost}) {
    if (a->size() != n) throw std::invalid_argument("every candidate array must have one value per candidate");
  }
  const std::int64_t* li = left_index.data();
  const double *la = left_arc.data(), *ra = right_arc.data(), *d = disparity.data(), *cs = cost.data();
  std::vector<double> best(n);
  std::vector<std::int64_t> back(n, -1);
  std::vector<std::int64_t> chain;
  {
    py::gil_scoped_release release;
    const double minus_inf = -std::numeric_limits<double>::infinity();
    std::int64_t start = 0;
    while (start < n) {
      std::int64_t stop = start + 1;
      while (stop < n && li[stop] == li[start]) ++stop;
      for (std::int64_t i = start; i < stop; ++i) {
        // the best chain ending before this left point that this candidate may extend
        std::int64_t arg = 0;
        double top = minus_inf;
        for (std::int64_t j = 0; j < start; ++j) {
          const double allowed = max_step + max_slope * (la[i] - la[j]);
          const double change = std::fabs(d[i] - d[j]);
          const bool feasible = (ra[j] < ra[i]) && (change <= allowed);
          const double through = feasible ? best[j] - change / allowed : minus_inf;
          if (through > top) {  // the first of equal maxima, as numpy's argmax
            top = through;
            arg = j;
          }
        }
        const bool extend = start > 0 && top > 0.0;
        best[i] = (extend ? top : 0.0) + reward - cs[i];
        back[i] = extend ? arg : -1;
      }
      start = stop;
    }
    if (n > 0) {
      std::int64_t c = 0;
      for (std::int64_t i = 1; i < n; ++i) {
        if (best[i] > best[c]) c = i;
      }
      while (c >= 0) {
        chain.push_back(c);
        c = back[c];
      }
      std::reverse(chain.begin(), chain.end());
    }
  }
  py::array_t<std::int64_t> out(static_cast<py::ssize_t>(chain.size()));
  std::copy(chain.begin(), chain.end(), out.mutable_data());
  return out;
}

}  // namespace

PYBIND11_MODULE(_photometric, m) {
  m.doc() = "The photometric matcher's shifted-strip differences and the row crossings' ordered chain";
  m.def("shifted_ssd", &shifted_ssd, py::arg("image"), py::arg("points"), py::arg("offsets"), py::arg("shifts"),
        py::arg("reference"), py::arg("threads") = 1,
        R"doc(Zero-mean squared differences of shifted strips (see photometric.shifted_costs).

image: HxW or HxWxC float32 (the right image, or a crop of it); points: (N, P, 2) float32 (x, y)
sample points of each strip in the image's pixels; offsets: (N, P) float64 or None, subtracted
from each sample's x as well; shifts: (N, K) float64, each strip's shifts (the sample at x - offset
- shift); reference: (N, P, C) float32, each strip's left samples (the differences are zero-mean:
each channel's mean over the strip is taken out of both). Cubic convolution (a = -0.75), edges
replicated. Returns (N, K) float64. The GIL is released; the strips are split over ``threads``.)doc");
  m.def("ordered_chain", &ordered_chain, py::arg("left_index"), py::arg("left_arc"), py::arg("right_arc"),
        py::arg("disparity"), py::arg("cost"), py::arg("max_step"), py::arg("max_slope"), py::arg("reward"),
        R"doc(interpolated.ordered_chain's dynamic programme: the chosen candidates' indices in order
(int64). left_index int64 non-decreasing; the rest float64, one per candidate; reward: what each
pair adds to a chain (before its costs). The GIL is released.)doc");
}
