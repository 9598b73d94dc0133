// Per-pixel part of the multiscale Hessian line filters (paper Section III, eq. 5-8), fused.
//
// For one scale σ, given the three Hessian entries (I_xx, I_xy, I_yy) of the image, compute each
// pixel's eigenvalues in closed form (mean ± radius, see _hessian.eigen_terms), the filter's
// response at that scale, and fold it into the running maximum over scales (eq. 8) and the scale
// that gave it. The numpy formulas in frangi.py / sato.py are the reference this code follows
// operation for operation (float32 throughout); doing it in one pass over the pixels instead of
// some twenty numpy passes is what makes it cheap. The GIL is released, so the two views of a
// stereo pair filter at the same time on two threads.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <optional>
#include <stdexcept>

namespace py = pybind11;

namespace {

using Image = py::array_t<float, py::array::c_style>;

constexpr float kTiny = 1e-30f;

// exp(x) in float32 to about 1 ulp, written so that the compiler vectorises it (libm's expf is
// a scalar call; the whole loop below runs several times faster with this one): x = n ln2 + r
// with |r| <= ln2 / 2, exp(r) by its Taylor polynomial to degree 7, times 2^n built in the
// exponent bits. Below -87 (where expf is subnormal or 0) it returns 0, as the numpy reference
// rounds those pixels' responses to 0.
inline float exp_vectorisable(float x) {
  const float clamped = x > 88.0f ? 88.0f : (x < -87.0f ? -87.0f : x);
  // round to nearest by the 1.5 * 2^23 trick (vectorises on any x86-64, unlike nearbyint)
  const float n = (clamped * 1.44269504088896341f + 12582912.0f) - 12582912.0f;
  const float r = (clamped - n * 0.693145751953125f) - n * 1.42860682030941723e-6f;
  float p = 1.0f / 5040.0f;
  p = p * r + 1.0f / 720.0f;
  p = p * r + 1.0f / 120.0f;
  p = p * r + 1.0f / 24.0f;
  p = p * r + 1.0f / 6.0f;
  p = p * r + 0.5f;
  p = p * r + 1.0f;
  p = p * r + 1.0f;
  const std::int32_t bits = (static_cast<std::int32_t>(n) + 127) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof scale);
  return x < -87.0f ? 0.0f : p * scale;
}

struct Views {
  const float* xx;
  const float* xy;
  const float* yy;
  float* best;
  float* best_scale;
  std::int64_t size;
};

Views check(const Image& i_xx, const Image& i_xy, const Image& i_yy, Image& best, Image& best_scale) {
  const auto n = i_xx.size();
  for (const Image* a : {&i_xy, &i_yy, static_cast<const Image*>(&best), static_cast<const Image*>(&best_scale)}) {
    if (a->size() != n || a->ndim() != i_xx.ndim()) throw std::invalid_argument("all arrays must have the same shape");
  }
  if (!best.writeable() || !best_scale.writeable()) throw std::invalid_argument("best and best_scale must be writeable");
  return {i_xx.data(), i_xy.data(), i_yy.data(), best.mutable_data(), best_scale.mutable_data(), n};
}

// best = max(best, value), and best_scale = sigma where value won (strictly: ties keep the smaller
// sigma, which came first). The scale is selected with integer masks: GCC will not vectorise
// the same select written as a conditional.
inline void keep_larger(float value, std::int32_t sigma_bits, float& best, float& best_scale) {
  const float previous = best;
  const std::int32_t won = -static_cast<std::int32_t>(value > previous);
  std::int32_t scale_bits;
  std::memcpy(&scale_bits, &best_scale, sizeof scale_bits);
  scale_bits = (scale_bits & ~won) | (sigma_bits & won);
  std::memcpy(&best_scale, &scale_bits, sizeof scale_bits);
  best = value > previous ? value : previous;
}

inline std::int32_t float_bits(float x) {
  std::int32_t bits;
  std::memcpy(&bits, &x, sizeof bits);
  return bits;
}

// On x86-64 the loops are also compiled for AVX-512F (16 floats at a time) and AVX2 (8) and the
// CPU picks at load time; elsewhere they are compiled once for the baseline.
// AVX-512F has fused multiply-add, which the compiler would use for a * b + c: one rounding
// instead of two, so a clone would differ from the others (and from the numpy reference) in
// the last bits. Every clone rounds each operation on its own.
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("fp-contract=off")
#endif
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define SUTUREKIT_CLONES __attribute__((target_clones("avx512f", "avx2", "default")))
#else
#define SUTUREKIT_CLONES
#endif

// -expm1(x) = 1 - exp(x), accurate also for small |x| (where 1 - exp(x) would cancel to 0 and
// lose the faint responses): the Taylor series of expm1 to degree 8 for |x| < 1/2 (error below
// 1e-9 there), 1 - exp(x) beyond.
inline float one_minus_exp(float x) {
  float p = 1.0f / 40320.0f;
  p = p * x + 1.0f / 5040.0f;
  p = p * x + 1.0f / 720.0f;
  p = p * x + 1.0f / 120.0f;
  p = p * x + 1.0f / 24.0f;
  p = p * x + 1.0f / 6.0f;
  p = p * x + 0.5f;
  p = p * x + 1.0f;
  const float small = -(p * x);
  const float large = 1.0f - exp_vectorisable(x);
  return (x > -0.5f && x < 0.5f) ? small : large;
}

// The loops take restrict pointers (the arrays never overlap: check() sees to distinct outputs)
// and have no branches, so the compiler vectorises them, exponentials included. The polarity is
// one sign for the image (+1 dark thread, -1 bright) or, with kPerPixel, one per pixel.
template <bool kPerPixel>
SUTUREKIT_CLONES void frangi_loop(const float* __restrict xx, const float* __restrict xy, const float* __restrict yy,
                                  const float* __restrict signs, float* __restrict best, float* __restrict best_scale,
                                  std::int64_t size, float sigma, float blob_gain, float structure_gain, float sign) {
  const std::int32_t sigma_bits = float_bits(sigma);
  for (std::int64_t k = 0; k < size; ++k) {
    const float mean = (kPerPixel ? signs[k] : sign) * ((xx[k] + yy[k]) * 0.5f);
    const float half_diff = (xx[k] - yy[k]) * 0.5f;
    const float radius = std::sqrt(half_diff * half_diff + xy[k] * xy[k]);
    const float structure = one_minus_exp((mean * mean + radius * radius) * structure_gain);
    const float denominator = mean + radius;
    const float ratio = (mean - radius) / (denominator > kTiny ? denominator : kTiny);
    float value = exp_vectorisable(ratio * ratio * blob_gain) * structure;
    value = mean > 0.0f ? value : 0.0f;  // lambda_2 <= 0: not a thread of this polarity
    keep_larger(value, sigma_bits, best[k], best_scale[k]);
  }
}

template <bool kPerPixel>
SUTUREKIT_CLONES void sato_loop(const float* __restrict xx, const float* __restrict xy, const float* __restrict yy,
                                const float* __restrict signs, float* __restrict best, float* __restrict best_scale,
                                std::int64_t size, float sigma, float gain, float sign) {
  const std::int32_t sigma_bits = float_bits(sigma);
  for (std::int64_t k = 0; k < size; ++k) {
    const float mean = (xx[k] + yy[k]) * 0.5f;
    const float half_diff = (xx[k] - yy[k]) * 0.5f;
    const float radius = std::sqrt(half_diff * half_diff + xy[k] * xy[k]);
    const float largest = mean * (kPerPixel ? signs[k] : sign) + radius;
    const float value = (largest > 0.0f ? largest : 0.0f) * gain;
    keep_larger(value, sigma_bits, best[k], best_scale[k]);
  }
}

// The per-pixel signs, if given: float32 of the same size, +1 (dark) or -1 (bright).
const float* sign_map(const std::optional<Image>& signs, std::int64_t size) {
  if (!signs) return nullptr;
  if (signs->size() != size) throw std::invalid_argument("signs must have the shape of the image");
  return signs->data();
}

// Frangi (eq. 7): exp(-R_b^2 / (2 beta^2)) * (1 - exp(-S^2 / (2 C^2))) where lambda_2 > 0, else 0.
// blob_gain = -1 / (2 beta^2); structure_gain = -1 / C_eff^2 (S^2 = 2 (mean^2 + radius^2)).
void frangi_update(const Image& i_xx, const Image& i_xy, const Image& i_yy, float sigma, float blob_gain,
                   float structure_gain, bool bright, Image best, Image best_scale, const std::optional<Image>& signs) {
  const Views v = check(i_xx, i_xy, i_yy, best, best_scale);
  const float* per_pixel = sign_map(signs, v.size);
  py::gil_scoped_release release;
  if (per_pixel) {
    frangi_loop<true>(v.xx, v.xy, v.yy, per_pixel, v.best, v.best_scale, v.size, sigma, blob_gain, structure_gain, 0.0f);
  } else {
    frangi_loop<false>(v.xx, v.xy, v.yy, nullptr, v.best, v.best_scale, v.size, sigma, blob_gain, structure_gain,
                       bright ? -1.0f : 1.0f);
  }
}

// Sato: gain * max(lambda_max, 0), lambda_max = sign * mean + radius (of the possibly negated image).
void sato_update(const Image& i_xx, const Image& i_xy, const Image& i_yy, float sigma, float gain, bool bright,
                 Image best, Image best_scale, const std::optional<Image>& signs) {
  const Views v = check(i_xx, i_xy, i_yy, best, best_scale);
  const float* per_pixel = sign_map(signs, v.size);
  py::gil_scoped_release release;
  if (per_pixel) {
    sato_loop<true>(v.xx, v.xy, v.yy, per_pixel, v.best, v.best_scale, v.size, sigma, gain, 0.0f);
  } else {
    sato_loop<false>(v.xx, v.xy, v.yy, nullptr, v.best, v.best_scale, v.size, sigma, gain, bright ? -1.0f : 1.0f);
  }
}

}  // namespace

PYBIND11_MODULE(_vesselness, m) {
  m.doc() = "Fused per-pixel Frangi / Sato responses and their maximum over scales (eq. 5-8)";
  m.def("frangi_update", &frangi_update, py::arg("i_xx"), py::arg("i_xy"), py::arg("i_yy"), py::arg("sigma"),
        py::arg("blob_gain"), py::arg("structure_gain"), py::arg("bright"), py::arg("best").noconvert(),
        py::arg("best_scale").noconvert(), py::arg("signs") = py::none(),
        "Fold Frangi's response at one scale into best / best_scale (float32 C-contiguous, in place); signs: optional per-pixel polarity (+1 dark, -1 bright).");
  m.def("sato_update", &sato_update, py::arg("i_xx"), py::arg("i_xy"), py::arg("i_yy"), py::arg("sigma"),
        py::arg("gain"), py::arg("bright"), py::arg("best").noconvert(), py::arg("best_scale").noconvert(), py::arg("signs") = py::none(),
        "Fold Sato's response at one scale into best / best_scale (float32 C-contiguous, in place); signs: optional per-pixel polarity (+1 dark, -1 bright).");
}
