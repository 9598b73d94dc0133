// Fast marching on a 2-D pixel grid: the core of suturekit.plugins.solvers.fast_marching.
//
// Solves the Eikonal equation |grad T| = 1 / F (paper eq. 12) outward from one or more source
// pixels with T = 0, freezing pixels in order of increasing T (Sethian's fast marching; paper
// Algorithm 1). Two schemes:
//
//   fmm  : the 4-neighbour cross stencil, eq. 13-14 (first order), optionally eq. 19 (second
//          order) on an axis whose two upwind neighbours are frozen and monotone.
//   mfmm : Hassouna and Farag's multistencil scheme (paper eq. 15-21, Table I): the cross stencil
//          and the 45-degree rotated stencil (spacing sqrt 2) over the 8 neighbours, combined by
//            "min"       the smaller of the two stencils' solutions (the paper's);
//            "quadratic" both stencils' terms in one quadratic (as in Kroon's msfm2d);
//            "aligned"   the solution of the stencil whose directions lie closer to the front's
//                        normal (see Marcher::closer_to_diagonal).
//
// Every stencil leads to the same kind of equation. Along each of its two directions the upwind
// term is g_k * max(T - v_k, 0)^2 with
//   first order  : v_k = T1,               g_k = 1 / delta^2
//   second order : v_k = (4 T1 - T2) / 3,  g_k = (3/2)^2 / delta^2          (eq. 19, C = 3/2)
// (T1, T2 the frozen neighbours one and two steps upwind, delta = 1 or sqrt 2), and
//   sum_k g_k * max(T - v_k, 0)^2 = 1 / F^2                                  (eq. 18, 20)
// The left side is continuous and strictly increasing in T above min v_k, so the root is unique.
// It is found exactly by adding terms in order of increasing v_k and stopping at the first term
// whose v_k is not below the root found so far (that term is not upwind): the upwind-term
// dropping rule, which never meets a negative discriminant except by rounding. The root exceeds
// every v_k used, and v_k >= T1, so a pixel is never earlier than a neighbour it was computed
// from (causality). Table I's second-order entries do not follow from eq. 18-19 as printed (its
// natural-stencil Upsilon_1 and Upsilon_3 disagree); the coefficients above are derived directly.
//
// Near a point source the solution is not smooth and eq. 19's one-sided differences are not
// second order: most of a point-source map's error is made in the first few pixels. The block of
// (2 r + 1)^2 pixels around each source is therefore seeded with the travel time along the
// straight segment from the source (exact for a constant speed), r = source_radius.
//
// Memory: the output times (8 bytes per pixel: frozen times, inf elsewhere), one int32 per pixel
// (heap position, or far / frozen) and the heap of the narrow band (12 bytes per band pixel).
// The speed is read in place.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace py = pybind11;

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kSqrt2 = 1.4142135623730951;
constexpr int32_t kFar = -1;     // not reached yet
constexpr int32_t kFrozen = -2;  // accepted: its time is final
// any value >= 0 is the pixel's position in the heap (a trial pixel)

enum Scheme : int { kSchemeFmm = 0, kSchemeMfmm = 1 };
enum Combine : int { kCombineMin = 0, kCombineQuadratic = 1, kCombineAligned = 2 };

// Min-heap (4-ary) of (tentative time, pixel) with decrease- and increase-key through the state
// array, which holds each trial pixel's position in the heap. Times and pixels are kept in two
// arrays so that comparing four children reads 32 contiguous bytes.
class BandHeap {
 public:
  explicit BandHeap(int32_t* position) : position_(position) {
    times_.reserve(4096);
    pixels_.reserve(4096);
  }

  bool empty() const { return times_.empty(); }
  size_t peak() const { return peak_; }
  double top_time() const { return times_[0]; }
  int64_t top_pixel() const { return pixels_[0]; }

  // The tentative time of a pixel not frozen (inf when it is not in the band).
  double tentative(int64_t pixel) const {
    const int32_t at = position_[pixel];
    return at >= 0 ? times_[static_cast<size_t>(at)] : kInf;
  }

  // Insert a far pixel, or change the time of a pixel already in the band.
  void set(int64_t pixel, double time) {
    const int32_t at = position_[pixel];
    if (at < 0) {
      times_.push_back(time);
      pixels_.push_back(static_cast<int32_t>(pixel));
      peak_ = std::max(peak_, times_.size());
      sift_up(times_.size() - 1, time, static_cast<int32_t>(pixel));
    } else {
      const size_t i = static_cast<size_t>(at);
      const bool lower = time < times_[i];
      if (lower)
        sift_up(i, time, static_cast<int32_t>(pixel));
      else
        sift_down(i, time, static_cast<int32_t>(pixel));
    }
  }

  // Remove the minimum; the caller marks it frozen.
  void pop() {
    const double time = times_.back();
    const int32_t pixel = pixels_.back();
    times_.pop_back();
    pixels_.pop_back();
    if (!times_.empty()) sift_down(0, time, pixel);
  }

 private:
  // 4-ary: the children of node i are 4 i + 1 ... 4 i + 4 (half the depth of a binary heap).
  static constexpr size_t kArity = 4;

  void place(size_t i, double time, int32_t pixel) {
    times_[i] = time;
    pixels_[i] = pixel;
    position_[pixel] = static_cast<int32_t>(i);
  }

  // Put (time, pixel) at node i or above it.
  void sift_up(size_t i, double time, int32_t pixel) {
    while (i > 0) {
      const size_t parent = (i - 1) / kArity;
      if (times_[parent] <= time) break;
      place(i, times_[parent], pixels_[parent]);
      i = parent;
    }
    place(i, time, pixel);
  }

  // Put (time, pixel) at node i or below it.
  void sift_down(size_t i, double time, int32_t pixel) {
    const size_t n = times_.size();
    const double* t = times_.data();
    for (;;) {
      const size_t first = kArity * i + 1;
      if (first >= n) break;
      size_t child = first;
      if (first + kArity <= n) {
        // all four children: a two-level tournament in arithmetic rather than branches, which
        // the comparisons of nearly equal times would keep mispredicting
        const size_t a = first + (t[first + 1] < t[first]);
        const size_t b = first + 2 + (t[first + 3] < t[first + 2]);
        const size_t pick_b = 0 - static_cast<size_t>(t[b] < t[a]);
        child = a ^ ((a ^ b) & pick_b);
      } else {
        for (size_t c = first + 1; c < n; ++c)
          if (t[c] < t[child]) child = c;
      }
      if (t[child] >= time) break;
      place(i, t[child], pixels_[child]);
      i = child;
    }
    place(i, time, pixel);
  }

  std::vector<double> times_;
  std::vector<int32_t> pixels_;
  int32_t* position_;
  size_t peak_ = 0;
};

// One upwind term g * max(T - v, 0)^2 of a stencil; v = inf when the direction has no frozen
// neighbour.
struct Term {
  double v;
  double g;
  double step;  // 1 / sqrt(g): the time one term alone adds per unit of slowness
};

// Solve sum_k g_k max(T - v_k, 0)^2 = rhs for T (the unique root above min v_k), dropping the
// terms that are not upwind. Works relative to the smallest v to keep the coefficients small.
template <int N>
__attribute__((always_inline)) inline double solve_upwind(Term* terms, double slowness) {
  const double rhs = slowness * slowness;
  if constexpr (N == 2) {
    // Without branches (they are data-dependent and mispredicted): both roots, then the one the
    // dropping rule picks. A term with v = inf only makes NaN or inf in the unused root.
    const bool swap = terms[1].v < terms[0].v;
    const Term lo = swap ? terms[1] : terms[0];
    const Term hi = swap ? terms[0] : terms[1];
    const double one = slowness * lo.step;
    const double w = hi.v - lo.v;
    const double a = lo.g + hi.g, b = hi.g * w, c = hi.g * w * w;
    const double disc = b * b - a * (c - rhs);
    const double two = (b + std::sqrt(disc > 0.0 ? disc : 0.0)) / a;
    return lo.v + (w < one ? two : one);
  }
  for (int i = 1; i < N; ++i) {  // insertion sort by v (N <= 4)
    const Term t = terms[i];
    int j = i - 1;
    while (j >= 0 && terms[j].v > t.v) {
      terms[j + 1] = terms[j];
      --j;
    }
    terms[j + 1] = t;
  }
  const double v0 = terms[0].v;
  if (!(v0 < kInf)) return kInf;
  double a = terms[0].g, b = 0.0, c = 0.0;
  double tau = slowness * terms[0].step;  // one term: T = v0 + sqrt(rhs / g0)
  for (int k = 1; k < N; ++k) {
    const double w = terms[k].v - v0;
    if (!(w < tau)) break;  // this term (and every later one) is not upwind
    const double g = terms[k].g;
    a += g;
    b += g * w;
    c += g * w * w;
    const double disc = b * b - a * (c - rhs);
    tau = (b + std::sqrt(disc > 0.0 ? disc : 0.0)) / a;
  }
  return v0 + tau;
}

struct Grid {
  int64_t height;
  int64_t width;
  const double* speed;
  double* time;    // frozen times; inf for every pixel not frozen
  int32_t* state;  // kFar, kFrozen or the heap position

  bool inside(int64_t x, int64_t y) const { return x >= 0 && y >= 0 && x < width && y < height; }
  // far enough from the border that every pixel two steps away exists
  bool interior(int64_t x, int64_t y) const {
    return x >= 2 && y >= 2 && x < width - 2 && y < height - 2;
  }
  // only frozen pixels have a finite time, so this reads the array the stencils read anyway
  bool frozen(int64_t pixel) const { return time[pixel] < kInf; }
  // the frozen time at (x, y), inf outside the image or when not frozen
  template <bool Checked>
  double frozen_time(int64_t x, int64_t y, int64_t pixel) const {
    if (Checked && !inside(x, y)) return kInf;
    return time[pixel];
  }
};

// The upwind term along the direction (dx, dy) (and its opposite) at pixel q = (x, y).
// The upwind side is the one whose adjacent frozen neighbour is earlier (eq. 14); eq. 19 is used
// on that side when the pixel two steps away is frozen and no later than the adjacent one. On a
// tie the side with the smaller eq. 19 value wins (then the second-order one), so the result does
// not depend on which way the direction points (a transposed image gives the transposed map).
template <bool Checked>
__attribute__((always_inline)) inline Term side_term(const Grid& grid, int64_t x, int64_t y,
                                                     int64_t q, int dx, int dy, int64_t offset,
                                                     double t1, double spacing, double inv_spacing2,
                                                     int order) {
  if (order != 2) return {t1, inv_spacing2, spacing};
  const double t2 = grid.frozen_time<Checked>(x + 2 * dx, y + 2 * dy, q + 2 * offset);
  const bool second = (t2 <= t1) & (t1 < kInf);  // selects, not branches
  return {second ? (4.0 * t1 - t2) * (1.0 / 3.0) : t1, second ? 2.25 * inv_spacing2 : inv_spacing2,
          second ? spacing / 1.5 : spacing};
}

template <bool Checked>
__attribute__((always_inline)) inline Term direction_term(const Grid& grid, int64_t x, int64_t y,
                                                          int64_t q, int dx, int dy, int64_t offset,
                                                          double spacing, int order) {
  const double inv_spacing2 = spacing == 1.0 ? 1.0 : 0.5;  // spacing is 1 or sqrt 2
  const double forward = grid.frozen_time<Checked>(x + dx, y + dy, q + offset);
  const double backward = grid.frozen_time<Checked>(x - dx, y - dy, q - offset);
  if ((forward == backward) & (forward < kInf)) [[unlikely]] {  // one rarely taken branch
    const Term a =
        side_term<Checked>(grid, x, y, q, dx, dy, offset, forward, spacing, inv_spacing2, order);
    const Term b =
        side_term<Checked>(grid, x, y, q, -dx, -dy, -offset, backward, spacing, inv_spacing2, order);
    return (a.v < b.v || (a.v == b.v && a.g >= b.g)) ? a : b;
  }
  // the earlier side (both inf: a term with v = inf, which the solver ignores)
  const int side = forward < backward ? 1 : -1;
  return side_term<Checked>(grid, x, y, q, side * dx, side * dy, side * offset,
                            std::min(forward, backward), spacing, inv_spacing2, order);
}

// tan(27.4 deg)^2: beyond this angle between the front's normal and the nearest axis the rotated
// stencil's second-order error is the smaller one (see Marcher::closer_to_diagonal); tan^2(2 theta) = 2.
constexpr double kAlignedSwitch2 = 0.5176 * 0.5176;

struct Marcher {
  Grid grid;
  int scheme;
  int order;
  int combine;

  template <bool Checked>
  double candidate(int64_t x, int64_t y, int64_t q) const {
    const double slowness = 1.0 / grid.speed[q];
    const int64_t ox = 1, oy = grid.width;
    const Term cross[2] = {direction_term<Checked>(grid, x, y, q, 1, 0, ox, 1.0, order),
                           direction_term<Checked>(grid, x, y, q, 0, 1, oy, 1.0, order)};
    Term work[4] = {cross[0], cross[1]};
    const double t_cross = solve_upwind<2>(work, slowness);
    if (scheme == kSchemeFmm) return t_cross;
    // "aligned" needs the rotated stencil only where the front runs closer to a diagonal
    if (combine == kCombineAligned && t_cross < kInf && !closer_to_diagonal(cross, t_cross))
      return t_cross;
    const Term rotated[2] = {direction_term<Checked>(grid, x, y, q, 1, 1, ox + oy, kSqrt2, order),
                             direction_term<Checked>(grid, x, y, q, 1, -1, ox - oy, kSqrt2, order)};
    if (combine == kCombineQuadratic) {
      // Both stencils' equations summed: axis terms + diagonal terms (weight 1/delta^2 = 1/2)
      // = 2 / F^2; as in Kroon's msfm2d, never worse than the cross stencil alone.
      Term both[4] = {cross[0], cross[1], rotated[0], rotated[1]};
      return std::min(t_cross, solve_upwind<4>(both, kSqrt2 * slowness));
    }
    work[0] = rotated[0];
    work[1] = rotated[1];
    const double t_rotated = solve_upwind<2>(work, slowness);
    if (combine == kCombineMin || !(t_rotated < kInf)) return std::min(t_cross, t_rotated);
    return t_rotated;  // aligned, and the front runs closer to a diagonal
  }

  // "aligned" takes the stencil whose directions lie closer to the front's normal. Near a point
  // source a one-sided second-order difference along a direction at angle phi to the normal errs
  // by about delta^2 sin^2(phi) cos(phi) / (3 r^2), always overestimating the slope; summed over
  // a stencil that goes as sin^2(2 theta) / 2 for the cross stencil and as cos^2(2 theta) for the
  // rotated one (delta^2 = 2), theta being the normal's angle to the nearest axis, estimated here
  // from the cross stencil's own slopes. ("min" instead picks whichever underestimates T most.)
  static bool closer_to_diagonal(const Term (&cross)[2], double t_cross) {
    // squared slopes along x and y: g (T - v)^2, or 0 for a direction that is not upwind
    const double dx = std::max(t_cross - cross[0].v, 0.0), dy = std::max(t_cross - cross[1].v, 0.0);
    const double sx = cross[0].g * dx * dx, sy = cross[1].g * dy * dy;
    return std::min(sx, sy) > kAlignedSwitch2 * std::max(sx, sy);
  }

  // Recompute every non-frozen neighbour of the pixel just frozen (Algorithm 1, lines 6-8).
  void update_neighbours(BandHeap& heap, int64_t p) const {
    // 32-bit division: pixel indices are below 2^31 and it is several times faster
    const uint32_t row = static_cast<uint32_t>(p) / static_cast<uint32_t>(grid.width);
    const int64_t py = row, px = p - static_cast<int64_t>(row) * grid.width;
    if (px >= 3 && py >= 3 && px < grid.width - 3 && py < grid.height - 3)
      update_neighbours_at<false>(heap, p, px, py);  // every neighbour is interior
    else
      update_neighbours_at<true>(heap, p, px, py);
  }

  template <bool NearBorder>
  void update_neighbours_at(BandHeap& heap, int64_t p, int64_t px, int64_t py) const {
    static constexpr int kDx[8] = {1, -1, 0, 0, 1, -1, 1, -1};
    static constexpr int kDy[8] = {0, 0, 1, -1, 1, -1, -1, 1};
    const int count = scheme == kSchemeFmm ? 4 : 8;
    for (int d = 0; d < count; ++d) {
      const int64_t nx = px + kDx[d], ny = py + kDy[d];
      if (NearBorder && !grid.inside(nx, ny)) continue;
      const int64_t n = p + kDx[d] + kDy[d] * grid.width;
      if (!grid.frozen(n)) {
        update<NearBorder>(heap, nx, ny, n, grid.time[p]);
      } else if (order == 2 && grid.time[n] == grid.time[p]) {
        // p is the second upwind pixel (eq. 19) of the pixel beyond n; frozen after n only on an
        // exact tie, which would otherwise leave the result to the heap's order among equals
        const int64_t fx = nx + kDx[d], fy = ny + kDy[d];
        if (NearBorder && !grid.inside(fx, fy)) continue;
        const int64_t f = n + kDx[d] + kDy[d] * grid.width;
        if (!grid.frozen(f)) update<true>(heap, fx, fy, f, grid.time[p]);
      }
    }
  }

  // Set a trial pixel's time from its current frozen neighbours: the latest, most informed
  // solution (it can exceed the previous one where a second-order term appeared or "aligned"
  // switched stencils), never earlier than the front (the pixel p just frozen at time front),
  // so that pixels freeze in order of time and an early stop leaves exactly the later ones.
  template <bool NearBorder>
  void update(BandHeap& heap, int64_t x, int64_t y, int64_t n, double front) const {
    const double t = std::max(front, (!NearBorder || grid.interior(x, y)) ? candidate<false>(x, y, n)
                                                                          : candidate<true>(x, y, n));
    if (t != heap.tentative(n)) heap.set(n, t);
  }
};

// Travel time along the straight segment from pixel (sx, sy) to (x, y): the potential 1/F
// (eq. 9, 11) interpolated bilinearly and integrated by the trapezoidal rule.
double straight_segment_time(const Grid& grid, int64_t sx, int64_t sy, int64_t x, int64_t y) {
  auto potential = [&](double fx, double fy) {
    const int64_t x0 =
        std::clamp<int64_t>(static_cast<int64_t>(std::floor(fx)), 0, grid.width - 1);
    const int64_t y0 =
        std::clamp<int64_t>(static_cast<int64_t>(std::floor(fy)), 0, grid.height - 1);
    const int64_t x1 = std::min<int64_t>(x0 + 1, grid.width - 1);
    const int64_t y1 = std::min<int64_t>(y0 + 1, grid.height - 1);
    const double ax = fx - static_cast<double>(x0), ay = fy - static_cast<double>(y0);
    auto at = [&](int64_t xx, int64_t yy) { return 1.0 / grid.speed[yy * grid.width + xx]; };
    return (1 - ax) * (1 - ay) * at(x0, y0) + ax * (1 - ay) * at(x1, y0) +
           (1 - ax) * ay * at(x0, y1) + ax * ay * at(x1, y1);
  };
  const double dx = static_cast<double>(x - sx), dy = static_cast<double>(y - sy);
  const double length = std::hypot(dx, dy);
  const int steps = std::max(2, static_cast<int>(std::ceil(4.0 * length)));
  double sum = 0.0;
  for (int i = 0; i <= steps; ++i) {
    const double f = static_cast<double>(i) / steps;
    const double weight = (i == 0 || i == steps) ? 0.5 : 1.0;
    sum += weight * potential(static_cast<double>(sx) + f * dx, static_cast<double>(sy) + f * dy);
  }
  return sum / steps * length;
}

struct MarchStats {
  int64_t frozen = 0;
  int64_t heap_peak = 0;
};

MarchStats march_core(Grid grid, const std::vector<int64_t>& sources, int scheme, int order,
                      int combine, int source_radius, const uint8_t* stop_mask, double max_time) {
  const int64_t pixels = grid.height * grid.width;
  std::fill(grid.time, grid.time + pixels, kInf);
  std::fill(grid.state, grid.state + pixels, kFar);
  BandHeap heap(grid.state);
  const Marcher marcher{grid, scheme, order, combine};
  MarchStats stats;

  int64_t remaining = 0;  // stop-mask pixels not yet frozen
  if (stop_mask != nullptr)
    for (int64_t i = 0; i < pixels; ++i) remaining += stop_mask[i] != 0;
  auto freeze = [&](int64_t p, double t) {
    grid.time[p] = t;
    grid.state[p] = kFrozen;
    ++stats.frozen;
    if (stop_mask != nullptr && stop_mask[p]) --remaining;
  };

  // The sources (T = 0) and the seeded block around each, frozen from the start; a seeded pixel
  // takes the earliest of the sources whose block holds it.
  std::vector<int64_t> seeds;
  auto for_each_block_pixel = [&](int64_t source, auto fn) {
    const int64_t sx = source % grid.width, sy = source / grid.width;
    const int64_t r = source_radius;
    for (int64_t y = std::max<int64_t>(0, sy - r); y <= std::min(grid.height - 1, sy + r); ++y)
      for (int64_t x = std::max<int64_t>(0, sx - r); x <= std::min(grid.width - 1, sx + r); ++x)
        fn(sx, sy, x, y, y * grid.width + x);
  };
  for (int64_t s : sources) {
    if (grid.frozen(s)) continue;  // a repeated source
    freeze(s, 0.0);
    seeds.push_back(s);
  }
  for (int64_t s : sources)
    for_each_block_pixel(s, [&](int64_t sx, int64_t sy, int64_t x, int64_t y, int64_t q) {
      if (grid.frozen(q) && grid.time[q] == 0.0) return;  // a source
      const double t = straight_segment_time(grid, sx, sy, x, y);
      if (!grid.frozen(q)) {
        freeze(q, t);
        seeds.push_back(q);
      } else if (t < grid.time[q]) {
        grid.time[q] = t;
      }
    });

  bool stopped = stop_mask != nullptr && remaining == 0;
  if (!stopped)
    for (int64_t p : seeds) marcher.update_neighbours(heap, p);
  while (!stopped && !heap.empty()) {
    const double t = heap.top_time();
    if (t > max_time) break;
    const int64_t p = heap.top_pixel();
    heap.pop();
    freeze(p, t);
    if (stop_mask != nullptr && remaining == 0) break;
    marcher.update_neighbours(heap, p);
  }
  // Pixels left in the band were never accepted and keep inf; so do seeds beyond max_time.
  for (int64_t p : seeds)
    if (grid.time[p] > max_time) grid.time[p] = kInf;
  stats.heap_peak = static_cast<int64_t>(heap.peak());
  return stats;
}

using SpeedArray = py::array_t<double, py::array::c_style | py::array::forcecast>;
using SourceArray = py::array_t<int64_t, py::array::c_style | py::array::forcecast>;
using MaskArray = py::array_t<uint8_t, py::array::c_style | py::array::forcecast>;

py::tuple march(SpeedArray speed, SourceArray sources, int scheme, int order, int combine,
                int source_radius, std::optional<MaskArray> stop_mask, double max_time) {
  if (speed.ndim() != 2) throw std::invalid_argument("speed must be a 2-D array");
  const int64_t height = speed.shape(0), width = speed.shape(1);
  if (height < 1 || width < 1) throw std::invalid_argument("speed must not be empty");
  if (height * width >= std::numeric_limits<int32_t>::max())
    throw std::invalid_argument("image too large (at most 2^31 - 2 pixels)");
  if (scheme != kSchemeFmm && scheme != kSchemeMfmm)
    throw std::invalid_argument("scheme must be 0 (fmm) or 1 (mfmm)");
  if (order != 1 && order != 2) throw std::invalid_argument("order must be 1 or 2");
  if (combine != kCombineMin && combine != kCombineQuadratic && combine != kCombineAligned)
    throw std::invalid_argument("combine must be 0 (min), 1 (quadratic) or 2 (aligned)");
  if (source_radius < 0 || source_radius > 64)
    throw std::invalid_argument("source_radius must be in [0, 64]");
  if (std::isnan(max_time) || max_time < 0.0)
    throw std::invalid_argument("max_time must be >= 0 (inf for no limit)");
  if (sources.ndim() != 2 || sources.shape(1) != 2 || sources.shape(0) < 1)
    throw std::invalid_argument("sources must be an (N, 2) array of (x, y) with N >= 1");
  std::vector<int64_t> source_pixels;
  auto src = sources.unchecked<2>();
  for (py::ssize_t s = 0; s < sources.shape(0); ++s) {
    const int64_t x = src(s, 0), y = src(s, 1);
    if (x < 0 || y < 0 || x >= width || y >= height)
      throw std::invalid_argument("source (" + std::to_string(x) + ", " + std::to_string(y) +
                                  ") is outside the " + std::to_string(width) + "x" +
                                  std::to_string(height) + " image");
    const int64_t pixel = y * width + x;
    source_pixels.push_back(pixel);
  }
  const uint8_t* mask = nullptr;
  if (stop_mask) {
    if (stop_mask->ndim() != 2 || stop_mask->shape(0) != height || stop_mask->shape(1) != width)
      throw std::invalid_argument("stop_mask must have the shape of speed");
    mask = stop_mask->data();
  }

  py::array_t<double> time({height, width});
  Grid grid{height, width, speed.data(), time.mutable_data(), nullptr};
  MarchStats stats;
  {
    py::gil_scoped_release release;
    // left uninitialised here: march_core fills it (a vector would zero it first)
    const std::unique_ptr<int32_t[]> state(new int32_t[static_cast<size_t>(height * width)]);
    grid.state = state.get();
    stats = march_core(grid, source_pixels, scheme, order, combine, source_radius, mask, max_time);
  }
  return py::make_tuple(time, stats.frozen, stats.heap_peak);
}


// ------------------------------------------------------------------------------------------------
// Walks down an arrival map (suturekit.plugins.tracers._walk): the per-step loops of the tracers'
// back propagation and steepest descent, here so that they cost microseconds, not a Python loop's
// milliseconds, and run with the GIL released (the other view's thread traces meanwhile). Each is
// the Python rule step for step — the same comparisons in the same order, so the same path; NaN
// compares false as in Python.

// any strides (a tracer walks a window cut from the whole map): read in place, not copied
using TimeArray = py::array_t<double, py::array::forcecast>;
using OffsetArray = py::array_t<int64_t, py::array::c_style | py::array::forcecast>;

// The walk's pixels as an (N, 2) int64 array of (x, y).
py::array_t<int64_t> as_path(const std::vector<int64_t>& xs, const std::vector<int64_t>& ys) {
  py::array_t<int64_t> out({static_cast<py::ssize_t>(xs.size()), static_cast<py::ssize_t>(2)});
  auto o = out.mutable_unchecked<2>();
  for (size_t i = 0; i < xs.size(); ++i) {
    o(i, 0) = xs[i];
    o(i, 1) = ys[i];
  }
  return out;
}

// The walks' step: the non-frozen pixel of ``ring`` (dx, dy offsets) round (x, y) with the
// smallest M below ``best`` (the first of equals), into best, bx, by; they stay as they are when
// there is none.
template <typename Map>
inline void least_on_ring(const Map& m, const std::vector<uint8_t>& frozen,
                          const std::vector<std::pair<int64_t, int64_t>>& ring, int64_t x,
                          int64_t y, double& best, int64_t& bx, int64_t& by) {
  const int64_t h = m.shape(0), w = m.shape(1);
  for (const auto& [dx, dy] : ring) {
    const int64_t nx = x + dx, ny = y + dy;
    if (nx >= 0 && nx < w && ny >= 0 && ny < h && !frozen[ny * w + nx] && m(ny, nx) < best) {
      best = m(ny, nx);
      bx = nx;
      by = ny;
    }
  }
}

// Back propagation (Algorithm 2 lines 13-15) from (x, y): while no pixel of the (2 step + 1)^2
// square around the current one has M <= 0, step to the non-frozen ring pixel (``ring``, (K, 2)
// dx, dy in the walk's order) with the smallest M (the first of equals), then freeze the square.
// Returns (path (N, 2) int64, start to the last point, reached): reached when a square held
// M <= 0 (its first smallest pixel, NaN as inf, is the path's last point).
py::tuple ring_walk(TimeArray time, int64_t x, int64_t y, int64_t step, OffsetArray ring,
                    int64_t max_steps) {
  if (time.ndim() != 2) throw std::invalid_argument("time must be a 2-D array");
  if (ring.ndim() != 2 || ring.shape(1) != 2) throw std::invalid_argument("ring must be (K, 2)");
  const int64_t h = time.shape(0), w = time.shape(1);
  if (x < 0 || y < 0 || x >= w || y >= h) throw std::invalid_argument("start outside the map");
  if (step < 1) throw std::invalid_argument("step must be at least 1");
  const auto m = time.unchecked<2>();
  std::vector<std::pair<int64_t, int64_t>> offsets;
  auto r = ring.unchecked<2>();
  for (py::ssize_t i = 0; i < ring.shape(0); ++i) offsets.emplace_back(r(i, 0), r(i, 1));
  std::vector<int64_t> xs{x}, ys{y};
  bool reached = m(y, x) <= 0.0;
  {
    py::gil_scoped_release release;
    std::vector<uint8_t> frozen(static_cast<size_t>(h * w), 0);
    frozen[y * w + x] = 1;
    for (int64_t s = 0; s < max_steps && !reached; ++s) {
      const int64_t x0 = std::max<int64_t>(x - step, 0), x1 = std::min<int64_t>(x + step + 1, w);
      const int64_t y0 = std::max<int64_t>(y - step, 0), y1 = std::min<int64_t>(y + step + 1, h);
      // numpy's argmin over the square with NaN as inf: the first smallest, row by row
      int64_t kx = x0, ky = y0;
      double smallest = std::isnan(m(ky, kx)) ? kInf : m(ky, kx);
      for (int64_t qy = y0; qy < y1; ++qy)
        for (int64_t qx = x0; qx < x1; ++qx) {
          const double v = std::isnan(m(qy, qx)) ? kInf : m(qy, qx);
          if (v < smallest) {
            smallest = v;
            kx = qx;
            ky = qy;
          }
        }
      if (m(ky, kx) <= 0.0) {  // the source is within reach: M(p_t) = 0
        xs.push_back(kx);
        ys.push_back(ky);
        reached = true;
        break;
      }
      double best = kInf;
      int64_t bx = -1, by = -1;
      least_on_ring(m, frozen, offsets, x, y, best, bx, by);
      for (int64_t qy = y0; qy < y1; ++qy)
        std::fill(frozen.begin() + qy * w + x0, frozen.begin() + qy * w + x1, 1);
      if (bx < 0) break;
      x = bx;
      y = by;
      xs.push_back(x);
      ys.push_back(y);
    }
  }
  return py::make_tuple(as_path(xs, ys), reached);
}

// Discrete steepest descent from (x, y): to the 8-neighbour (in the order +x, then round
// counter-clockwise in image rows) with the steepest fall (M(p) - M(n)) / |p - n| (> 0, the
// first of equals), until M <= 0 or no neighbour is lower (at most H * W steps). Returns the
// path (N, 2) int64, start first.
py::array_t<int64_t> descent_walk(TimeArray time, int64_t x, int64_t y) {
  if (time.ndim() != 2) throw std::invalid_argument("time must be a 2-D array");
  const int64_t h = time.shape(0), w = time.shape(1);
  if (x < 0 || y < 0 || x >= w || y >= h) throw std::invalid_argument("start outside the map");
  static constexpr int64_t kDx[8] = {1, 1, 0, -1, -1, -1, 0, 1};
  static constexpr int64_t kDy[8] = {0, 1, 1, 1, 0, -1, -1, -1};
  const double diagonal = std::hypot(1.0, 1.0);
  const auto m = time.unchecked<2>();
  std::vector<int64_t> xs{x}, ys{y};
  {
    py::gil_scoped_release release;
    double current = m(y, x);
    for (int64_t s = 0; s < h * w && !(current <= 0.0); ++s) {
      double best_slope = 0.0, bt = current;
      int64_t bx = -1, by = -1;
      for (int k = 0; k < 8; ++k) {
        const int64_t nx = x + kDx[k], ny = y + kDy[k];
        if (nx >= 0 && nx < w && ny >= 0 && ny < h) {
          const double there = m(ny, nx);
          const double slope = (current - there) / (kDx[k] != 0 && kDy[k] != 0 ? diagonal : 1.0);
          if (slope > best_slope) {  // strictly downhill; NaN compares false
            best_slope = slope;
            bx = nx;
            by = ny;
            bt = there;
          }
        }
      }
      if (bx < 0) break;
      x = bx;
      y = by;
      current = bt;
      xs.push_back(x);
      ys.push_back(y);
    }
  }
  return as_path(xs, ys);
}

// The median of the last ``count`` values (all of them when fewer), as tracers._walk._median
// computes it.
double median_of_last(const std::vector<double>& values, size_t count) {
  const size_t n = std::min(count, values.size());
  std::vector<double> ordered(values.end() - static_cast<std::ptrdiff_t>(n), values.end());
  std::sort(ordered.begin(), ordered.end());
  return n % 2 ? ordered[n / 2] : 0.5 * (ordered[n / 2 - 1] + ordered[n / 2]);
}

// numpy's argmax: the first largest value, or the first NaN.
size_t first_argmax(const std::vector<double>& values) {
  size_t k = 0;
  if (std::isnan(values[0])) return 0;
  for (size_t i = 1; i < values.size(); ++i) {
    if (std::isnan(values[i])) return i;
    if (values[i] > values[k]) k = i;
  }
  return k;
}

struct FrontWalk {
  std::vector<int64_t> xs, ys;
  int64_t turning = -1;  // -1: not set by a stop
  int reason = 0;        // 0 max-steps, 1 turning, 2 left-thread, 3 dead-end
  double ridge_level = std::numeric_limits<double>::quiet_NaN();
};

// Front propagation's loop (tracers._walk.front_propagation, eq. 22, Fig. 4-5), step for step:
// the quickest non-frozen ring pixel, or with ties the strongest (and straightest) among the
// near-quickest (`_step_on_ring`); the χ stop, the off-thread stop. R: the response's type.
// Scores are response + weight * (ux h_x + uy h_y), evaluated in numpy's order (x86-64 has no
// fused multiply-add without -mfma, so the rounding is numpy's).
template <typename R>
FrontWalk front_walk_core(const py::detail::unchecked_reference<double, 2>& t,
                          const R* response, py::ssize_t rs0, py::ssize_t rs1,
                          const py::detail::unchecked_reference<bool, 2>* thread, int64_t x,
                          int64_t y, int64_t chi, int64_t step,
                          const std::vector<std::pair<int64_t, int64_t>>& ring,
                          const std::vector<double>& ux, const std::vector<double>& uy,
                          int64_t max_off_thread, double tie, double on_level, int64_t first_x,
                          int64_t first_y, double straightness, int64_t max_steps) {
  const int64_t h = t.shape(0), w = t.shape(1);
  auto resp = [&](int64_t yy, int64_t xx) {
    return static_cast<double>(
        *reinterpret_cast<const R*>(reinterpret_cast<const char*>(response) + yy * rs0 + xx * rs1));
  };
  FrontWalk out;
  std::vector<uint8_t> frozen(static_cast<size_t>(h * w), 0);
  frozen[y * w + x] = 1;
  out.xs.push_back(x);
  out.ys.push_back(y);
  std::vector<double> sorted_times{t(y, x)};
  int64_t last_on_thread = 0, off_run = 0;
  const bool ties = response != nullptr && tie > 0;
  const bool use_level = response != nullptr && on_level > 0;
  std::vector<double> increases, ridge_values, score;
  std::vector<int64_t> cand_x, cand_y;
  std::vector<double> cand_t, cand_ux, cand_uy;
  for (int64_t k = 0; k < max_steps; ++k) {
    double best = kInf;
    int64_t bx = -1, by = -1;
    if (k == 0 && first_x >= 0) {
      bx = first_x;
      by = first_y;
      best = t(by, bx);
    } else if (ties && !increases.empty()) {
      const double window = tie * median_of_last(increases, 16);
      bool has_heading = false;
      double hx = 0.0, hy = 0.0;
      if (straightness > 0 && out.xs.size() >= 2) {
        const size_t back = out.xs.size() >= 4 ? out.xs.size() - 4 : 0;
        const int64_t ix = x - out.xs[back], iy = y - out.ys[back];
        const double norm = std::hypot(static_cast<double>(ix), static_cast<double>(iy));
        if (norm > 0) {
          has_heading = true;
          hx = ix / norm;
          hy = iy / norm;
        }
      }
      const double weight =
          straightness * (ridge_values.empty() ? 1.0 : median_of_last(ridge_values, 32));
      cand_x.clear(), cand_y.clear(), cand_t.clear(), cand_ux.clear(), cand_uy.clear();
      for (size_t i = 0; i < ring.size(); ++i) {
        const int64_t nx = x + ring[i].first, ny = y + ring[i].second;
        if (nx >= 0 && nx < w && ny >= 0 && ny < h) {
          cand_x.push_back(nx), cand_y.push_back(ny), cand_t.push_back(t(ny, nx));
          cand_ux.push_back(ux[i]), cand_uy.push_back(uy[i]);
        }
      }
      double quickest = kInf;
      bool any = false;
      for (size_t i = 0; i < cand_x.size(); ++i)
        if (!frozen[cand_y[i] * w + cand_x[i]] && cand_t[i] < kInf) {
          any = true;
          quickest = std::min(quickest, cand_t[i]);
        }
      if (any) {
        const double here = t(y, x);
        const double limit = (here > quickest ? here : quickest) + window;
        score.assign(cand_x.size(), -kInf);
        for (size_t i = 0; i < cand_x.size(); ++i) {
          const bool ok = !frozen[cand_y[i] * w + cand_x[i]] && cand_t[i] < kInf && cand_t[i] <= limit;
          if (!ok) continue;
          double s = resp(cand_y[i], cand_x[i]);
          if (has_heading && weight > 0) s = s + weight * (cand_ux[i] * hx + cand_uy[i] * hy);
          score[i] = s;
        }
        const size_t pick = first_argmax(score);
        best = cand_t[pick];
        bx = cand_x[pick];
        by = cand_y[pick];
      }
    } else {
      least_on_ring(t, frozen, ring, x, y, best, bx, by);
    }
    if (best > sorted_times[0] && bx >= 0 && best - t(y, x) > 0) increases.push_back(best - t(y, x));
    for (int64_t qy = std::max<int64_t>(y - step, 0); qy < std::min<int64_t>(y + step + 1, h); ++qy)
      for (int64_t qx = std::max<int64_t>(x - step, 0); qx < std::min<int64_t>(x + step + 1, w); ++qx)
        frozen[qy * w + qx] = 1;
    if (bx < 0) {
      out.reason = 3;
      break;
    }
    x = bx;
    y = by;
    out.xs.push_back(x);
    out.ys.push_back(y);
    const auto above = std::upper_bound(sorted_times.begin(), sorted_times.end(), best);
    const int64_t larger = sorted_times.end() - above;
    sorted_times.insert(above, best);
    if (larger >= chi) {
      out.reason = 1;
      out.turning = static_cast<int64_t>(out.xs.size()) - 1;
      break;
    }
    if (thread != nullptr) {
      bool on = (*thread)(y, x);
      if (on && use_level) {
        const double r = resp(y, x);
        if (!ridge_values.empty()) on = r >= on_level * median_of_last(ridge_values, 32);
        if (on) ridge_values.push_back(r);
      }
      if (on) {
        last_on_thread = static_cast<int64_t>(out.xs.size()) - 1;
        off_run = 0;
      } else if (++off_run > max_off_thread) {
        out.reason = 2;
        out.turning = last_on_thread;
        break;
      }
    }
  }
  if (out.turning < 0)
    out.turning = thread != nullptr ? last_on_thread : static_cast<int64_t>(out.xs.size()) - 1;
  if (!ridge_values.empty()) out.ridge_level = median_of_last(ridge_values, 32);
  return out;
}

// Front propagation's loop (see tracers._walk.front_propagation). ``ring``: (K, 2) int64 dx, dy
// in the walk's order; ``ux``, ``uy``: the ring's unit directions; ``thread``: HxW bool or None;
// ``response``: HxW float32 or float64, or None; ``first``: (x, y) of the first step or (-1, -1).
// Returns (path (N, 2) int64, turning index, reason code, ridge level).
py::tuple front_walk(TimeArray time, int64_t x, int64_t y, int64_t chi, int64_t step,
                     OffsetArray ring, py::array_t<double, py::array::forcecast> ux,
                     py::array_t<double, py::array::forcecast> uy,
                     std::optional<py::array_t<bool>> thread, int64_t max_off_thread,
                     std::optional<py::array> response, double tie, double on_level,
                     int64_t first_x, int64_t first_y, double straightness, int64_t max_steps) {
  if (time.ndim() != 2) throw std::invalid_argument("time must be a 2-D array");
  const int64_t h = time.shape(0), w = time.shape(1);
  if (x < 0 || y < 0 || x >= w || y >= h) throw std::invalid_argument("start outside the map");
  if (first_x >= w || first_y >= h || (first_x >= 0) != (first_y >= 0))
    throw std::invalid_argument("first step outside the map");
  if (step < 1) throw std::invalid_argument("step must be at least 1");
  if (ring.ndim() != 2 || ring.shape(1) != 2 || ux.size() != ring.shape(0) || uy.size() != ring.shape(0))
    throw std::invalid_argument("ring must be (K, 2) with K unit directions");
  std::vector<std::pair<int64_t, int64_t>> offsets;
  auto r = ring.unchecked<2>();
  for (py::ssize_t i = 0; i < ring.shape(0); ++i) offsets.emplace_back(r(i, 0), r(i, 1));
  const std::vector<double> ux_v(ux.data(), ux.data() + ux.size()), uy_v(uy.data(), uy.data() + uy.size());
  auto check_shape = [&](const py::array& a, const char* what) {
    if (a.ndim() != 2 || a.shape(0) != h || a.shape(1) != w)
      throw std::invalid_argument(std::string(what) + " must have the shape of time");
  };
  std::optional<py::detail::unchecked_reference<bool, 2>> mask;
  if (thread) {
    check_shape(*thread, "thread");
    mask.emplace(thread->unchecked<2>());
  }
  py::array resp_array;
  bool single = false;
  if (response) {
    check_shape(*response, "response");
    single = response->dtype().is(py::dtype::of<float>());
    resp_array = single ? *response : py::array_t<double, py::array::forcecast>(*response);
  }
  const auto t = time.unchecked<2>();
  FrontWalk walk;
  {
    py::gil_scoped_release release;
    const auto* m = mask ? &*mask : nullptr;
    const void* data = response ? resp_array.data() : nullptr;
    const py::ssize_t s0 = response ? resp_array.strides(0) : 0, s1 = response ? resp_array.strides(1) : 0;
    if (single)
      walk = front_walk_core<float>(t, static_cast<const float*>(data), s0, s1, m, x, y, chi, step, offsets,
                                    ux_v, uy_v, max_off_thread, tie, on_level, first_x, first_y,
                                    straightness, max_steps);
    else
      walk = front_walk_core<double>(t, static_cast<const double*>(data), s0, s1, m, x, y, chi, step,
                                     offsets, ux_v, uy_v, max_off_thread, tie, on_level, first_x,
                                     first_y, straightness, max_steps);
  }
  return py::make_tuple(as_path(walk.xs, walk.ys), walk.turning, walk.reason, walk.ridge_level);
}

}  // namespace

// The upwind slope of the arrival map at pixels (tracers._walk.arrival_slope, operation for
// operation): the largest (M(p) - M(q)) / |p - q| over the 8-neighbours q that the front reached
// (0 if none is lower), inf where M(p) itself is not finite; NaN propagates as numpy's maximum.
py::array_t<double> arrival_slope(TimeArray time, OffsetArray xs, OffsetArray ys) {
  if (time.ndim() != 2) throw std::invalid_argument("time must be a 2-D array");
  if (xs.size() != ys.size()) throw std::invalid_argument("xs and ys must have one value each per pixel");
  const int64_t h = time.shape(0), w = time.shape(1), n = xs.size();
  const auto m = time.unchecked<2>();
  const int64_t* px = xs.data();
  const int64_t* py = ys.data();
  for (int64_t k = 0; k < n; ++k) {
    if (px[k] < 0 || py[k] < 0 || px[k] >= w || py[k] >= h) throw std::invalid_argument("a pixel outside the map");
  }
  py::array_t<double> out(static_cast<py::ssize_t>(n));
  double* slope = out.mutable_data();
  {
    py::gil_scoped_release release;
    static constexpr int64_t kDx[8] = {1, 1, 0, -1, -1, -1, 0, 1};
    static constexpr int64_t kDy[8] = {0, 1, 1, 1, 0, -1, -1, -1};
    const double diagonal = std::hypot(1.0, 1.0);
    for (int64_t k = 0; k < n; ++k) {
      const int64_t x = px[k], y = py[k];
      const double here = m(y, x);
      double best = 0.0;
      for (int d = 0; d < 8; ++d) {
        const int64_t nx = x + kDx[d], ny = y + kDy[d];
        const double there = (nx >= 0 && nx < w && ny >= 0 && ny < h) ? m(ny, nx) : kInf;
        const double fall = std::isfinite(there) ? (here - there) / (kDx[d] != 0 && kDy[d] != 0 ? diagonal : 1.0) : 0.0;
        best = (std::isnan(best) || std::isnan(fall)) ? std::numeric_limits<double>::quiet_NaN() : std::max(best, fall);
      }
      slope[k] = std::isfinite(here) ? best : kInf;
    }
  }
  return out;
}

// The detours of a traced pixel path (tracers._detour.find_detours, which this follows operation
// for operation, so the detours are the numpy reference's): for each start i (after the last
// detour taken) the farthest j within ``reach`` points whose chord is min_chord..max_chord long,
// whose path between is at most max_arc and at least min_ratio times the chord plus min_extra,
// whose chord points within acos(cos_max) of the heading over the ``heading`` points before i and
// after j, and whose chord's straight 8-connected run (tracers._walk.line_runs) lies on the mask.
// Returns (K, 2) int64 (i, j) pairs in order.
#pragma GCC push_options
#pragma GCC optimize("fp-contract=off")
py::array_t<int64_t> find_detours(OffsetArray path, MaskArray on_thread, double max_chord, double max_arc, double min_chord,
                                  double min_ratio, double min_extra, double cos_max, int64_t heading) {
  if (path.ndim() != 2 || path.shape(1) != 2) throw std::invalid_argument("path must be (N, 2)");
  if (on_thread.ndim() != 2) throw std::invalid_argument("on_thread must be a 2-D mask");
  if (heading < 0) throw std::invalid_argument("heading must be >= 0");
  const int64_t n = path.shape(0), h = on_thread.shape(0), w = on_thread.shape(1);
  const int64_t* p = path.data();
  const uint8_t* mask = on_thread.data();
  std::vector<int64_t> found;
  {
    py::gil_scoped_release release;
    if (n >= 2 * heading + 3) {
      std::vector<double> arc(n, 0.0);
      for (int64_t k = 1; k < n; ++k) {
        arc[k] = arc[k - 1] + std::hypot(static_cast<double>(p[2 * k]) - static_cast<double>(p[2 * k - 2]),
                                         static_cast<double>(p[2 * k + 1]) - static_cast<double>(p[2 * k - 1]));
      }
      const int64_t reach = std::min<int64_t>(std::lower_bound(arc.begin(), arc.end(), max_arc) - arc.begin() + 1, n - 1);
      auto aligned = [&](double ux, double uy, int64_t a, int64_t b) {  // the heading from point a to point b
        const double hx = static_cast<double>(p[2 * b]) - static_cast<double>(p[2 * a]);
        const double hy = static_cast<double>(p[2 * b + 1]) - static_cast<double>(p[2 * a + 1]);
        const double norm = std::max(std::hypot(hx, hy), 1e-12);
        return (ux * hx + uy * hy) / norm >= cos_max;
      };
      auto chord_on = [&](int64_t a, int64_t b) {
        const int64_t x0 = p[2 * a], y0 = p[2 * a + 1], dx = p[2 * b] - x0, dy = p[2 * b + 1] - y0;
        const int64_t steps = std::max(std::abs(dx), std::abs(dy)), count = std::max<int64_t>(steps, 1);
        for (int64_t k = 0; k <= steps; ++k) {
          const double t = static_cast<double>(k) / static_cast<double>(count);
          const int64_t x = static_cast<int64_t>(std::floor(static_cast<double>(x0) + t * static_cast<double>(dx) + 0.5));
          const int64_t y = static_cast<int64_t>(std::floor(static_cast<double>(y0) + t * static_cast<double>(dy) + 0.5));
          if (x < 0 || y < 0 || x >= w || y >= h || !mask[y * w + x]) return false;
        }
        return true;
      };
      const double far_squared = (max_chord + 1e-6) * (max_chord + 1e-6) + 1e-6;
      const double near_squared = min_chord > 1e-6 ? (min_chord - 1e-6) * (min_chord - 1e-6) - 1e-6 : -1.0;
      int64_t next_free = 0;
      for (int64_t i = heading; i < n - heading; ++i) {
        if (i < next_free) continue;
        for (int64_t step = reach; step >= 1; --step) {  // the farthest j first
          const int64_t j = i + step;
          if (j >= n - heading) continue;
          const double span = arc[j] - arc[i];
          if (!(span <= max_arc)) continue;
          const double cx = static_cast<double>(p[2 * j]) - static_cast<double>(p[2 * i]);
          const double cy = static_cast<double>(p[2 * j + 1]) - static_cast<double>(p[2 * i + 1]);
          // the chord's squared length is exact (integer pixels): a margin-wide test first, so
          // that hypot runs only near and inside the allowed lengths (its results decide)
          const double squared = cx * cx + cy * cy;
          if (squared > far_squared || squared < near_squared) continue;
          if (min_ratio > 0.0) {  // and the stretch long enough for the chord: length <= (span - min_extra) / min_ratio
            const double longest = (span - min_extra) / min_ratio;
            if (longest < -1e-6 || squared > (longest + 1e-6) * (longest + 1e-6) + 1e-6) continue;
          }
          const double length = std::hypot(cx, cy);
          if (!(length >= min_chord && length <= max_chord && span >= min_ratio * length + min_extra)) continue;
          const double ux = cx / std::max(length, 1e-12), uy = cy / std::max(length, 1e-12);
          if (!aligned(ux, uy, i - heading, i) || !aligned(ux, uy, j, j + heading) || !chord_on(i, j)) continue;
          found.push_back(i);
          found.push_back(j);
          next_free = j;
          break;
        }
      }
    }
  }
  py::array_t<int64_t> out({static_cast<py::ssize_t>(found.size() / 2), static_cast<py::ssize_t>(2)});
  std::copy(found.begin(), found.end(), out.mutable_data());
  return out;
}
#pragma GCC pop_options

PYBIND11_MODULE(_fmm, m) {
  m.doc() = "Fast marching (FMM, eq. 13-14, 19) and multistencil fast marching (MFMM, eq. 15-21)";
  m.def("march", &march, py::arg("speed"), py::arg("sources"), py::arg("scheme"),
        py::arg("order"), py::arg("combine"), py::arg("source_radius"), py::arg("stop_mask"),
        py::arg("max_time"),
        R"doc(Arrival times from the source pixels over a speed map (see fast_marching.arrival_time).

speed: HxW float64 (> 0 and finite: not checked here); sources: (N, 2) int64 (x, y) pixels;
scheme: 0 fmm, 1 mfmm; order: 1 or 2; combine: 0 min, 1 quadratic, 2 aligned (mfmm only);
source_radius: the (2 r + 1)^2 block around each source is seeded with straight-segment times;
stop_mask: HxW uint8 or None (stop once every nonzero pixel is frozen); max_time: stop once the
next time exceeds it (inf for no limit). Returns (time, frozen_count, heap_peak); pixels never
frozen are inf. The GIL is released while marching.)doc");

  m.def("ring_walk", &ring_walk, py::arg("time"), py::arg("x"), py::arg("y"), py::arg("step"),
        py::arg("ring"), py::arg("max_steps"),
        R"doc(Back propagation's loop (see tracers._walk.back_propagation): from (x, y), step to the
quickest non-frozen pixel of ``ring`` ((K, 2) int64 dx, dy, in order) and freeze the
(2 step + 1)^2 square, until a square holds M <= 0. Returns (path (N, 2) int64 from the start,
reached). The GIL is released while walking.)doc");
  m.def("descent_walk", &descent_walk, py::arg("time"), py::arg("x"), py::arg("y"),
        R"doc(Steepest descent's loop (see tracers._walk.descent_path): the path (N, 2) int64 from
(x, y) down to M <= 0 or a pixel with no lower 8-neighbour. The GIL is released while walking.)doc");
  m.def("front_walk", &front_walk, py::arg("time"), py::arg("x"), py::arg("y"), py::arg("chi"),
        py::arg("step"), py::arg("ring"), py::arg("ux"), py::arg("uy"), py::arg("thread"),
        py::arg("max_off_thread"), py::arg("response"), py::arg("tie"), py::arg("on_level"),
        py::arg("first_x"), py::arg("first_y"), py::arg("straightness"), py::arg("max_steps"),
        R"doc(Front propagation's loop (see tracers._walk.front_propagation): returns (path (N, 2)
int64 from the start, turning index, reason: 0 max-steps, 1 turning, 2 left-thread, 3 dead-end,
ridge level (NaN without one)). The GIL is released while walking.)doc");
  m.def("arrival_slope", &arrival_slope, py::arg("time"), py::arg("xs"), py::arg("ys"),
        R"doc(tracers._walk.arrival_slope: the upwind slope of the arrival map at the pixels (xs, ys) (int64,
inside the map); float64, inf where the map is not finite. The GIL is released.)doc");
  m.def("find_detours", &find_detours, py::arg("path"), py::arg("on_thread"), py::arg("max_chord"), py::arg("max_arc"),
        py::arg("min_chord"), py::arg("min_ratio"), py::arg("min_extra"), py::arg("cos_max"), py::arg("heading"),
        R"doc(tracers._detour.find_detours's search: path (N, 2) int64 pixels, on_thread HxW uint8 (nonzero:
on the thread); returns the detours as (K, 2) int64 (i, j) index pairs. The GIL is released.)doc");
}
