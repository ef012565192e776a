#include "scene/gaussians.h"

#include <algorithm>
#include <sstream>
#include <stdexcept>
#include <utility>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_sort.h>
#include <cmath>

namespace splatray {

namespace {

// Spreads the low 10 bits of x so that two zero bits follow each.
uint32_t spread_bits(uint32_t x) {
    x &= 0x3ff;
    x = (x | (x << 16)) & 0x030000ff;
    x = (x | (x << 8)) & 0x0300f00f;
    x = (x | (x << 4)) & 0x030c30c3;
    x = (x | (x << 2)) & 0x09249249;
    return x;
}

}  // namespace

std::vector<uint32_t> morton_order(size_t n, const float* points) {
    Vec3 lower(INFINITY, INFINITY, INFINITY), upper(-INFINITY, -INFINITY, -INFINITY);
    for (size_t i = 0; i < n; ++i)
        for (int a = 0; a < 3; ++a) {
            lower[a] = std::min(lower[a], points[3 * i + a]);
            upper[a] = std::max(upper[a], points[3 * i + a]);
        }
    // Each key holds the code above the index: sorting keys sorts by code, then by index (a stable order).
    std::vector<uint64_t> keys(n);
    tbb::parallel_for(tbb::blocked_range<size_t>(0, n, 4096), [&](const tbb::blocked_range<size_t>& range) {
        for (size_t i = range.begin(); i != range.end(); ++i) {
            uint64_t code = 0;
            for (int a = 0; a < 3; ++a) {
                const float extent = upper[a] - lower[a];
                const float unit = extent > 0 ? (points[3 * i + a] - lower[a]) / extent : 0.0f;
                const float cell = unit > 0 ? std::min(unit, 1.0f) * 1023.0f : 0.0f;  // NaN in cell 0
                code |= uint64_t(spread_bits(uint32_t(cell))) << a;
            }
            keys[i] = code << 32 | i;
        }
    });
    tbb::parallel_sort(keys.begin(), keys.end());
    std::vector<uint32_t> order(n);
    for (size_t i = 0; i < n; ++i) order[i] = uint32_t(keys[i]);
    return order;
}

GaussianSet::GaussianSet(size_t n, const float* means, const float* scales, const float* rotations,
                         const float* opacities, const float* sh, int sh_degree, bool spatial_order)
    : particles_(n),
      extents_(n),
      sh_(n * 3 * (sh_degree + 1) * (sh_degree + 1)),
      sh_degree_(sh_degree),
      spatially_ordered_(spatial_order) {
    reach_ = Box{Vec3(INFINITY, INFINITY, INFINITY), Vec3(-INFINITY, -INFINITY, -INFINITY)};
    for (size_t i = 0; i < n; ++i) {
        const Vec3 mean(means + 3 * i), s(scales + 3 * i);
        if (!traceable(mean, s)) {
            std::ostringstream message;
            message << "Gaussian " << i << " (mean " << mean.x << ", " << mean.y << ", " << mean.z << ", scales "
                    << s.x << ", " << s.y << ", " << s.z << ") reaches beyond +-" << kMaxCoordinate
                    << ", which the ray tracer cannot hold (GaussianCloud.sanitized() drops such outliers)";
            throw std::invalid_argument(message.str());
        }
        const float r = kMaxBoundSigmas * std::max({std::fabs(s.x), std::fabs(s.y), std::fabs(s.z)});
        for (int a = 0; a < 3; ++a) {
            reach_.lower[a] = std::min(reach_.lower[a], mean[a] - r);
            reach_.upper[a] = std::max(reach_.upper[a], mean[a] + r);
        }
    }
    std::vector<uint32_t> order;
    if (spatial_order) order = morton_order(n, means);
    const size_t sh_floats = 3 * size_t(sh_count());
    const auto store = [&](size_t position) {
        const size_t i = spatial_order ? order[position] : position;
        std::copy(sh + i * sh_floats, sh + (i + 1) * sh_floats, sh_.begin() + long(position * sh_floats));
        const float* q = rotations + 4 * i;
        const Mat3 r = rotation_from_quaternion(q[0], q[1], q[2], q[3]);
        const Vec3 s(scales + 3 * i);
        Particle& p = particles_[position];
        p.mean = Vec3(means + 3 * i);
        p.opacity = opacities[i];
        p.log_opacity = std::log(p.opacity);
        p.log_density = log_peak_density(p.opacity, s);
        p.float_profile = std::max({s.x, s.y, s.z}) <= kFloatProfileAspect * std::min({s.x, s.y, s.z});
        Vec3 extent;
        for (int row = 0; row < 3; ++row) {
            for (int col = 0; col < 3; ++col) p.whitening.m[row][col] = r.m[col][row] / s[row];
            // Half extent along object axis `row` of the unit-radius ellipsoid: |row of R S|.
            extent[row] = length(Vec3(r.m[row][0] * s.x, r.m[row][1] * s.y, r.m[row][2] * s.z));
        }
        extents_[position] = extent;
    };
    tbb::parallel_for(tbb::blocked_range<size_t>(0, n, 4096), [&](const tbb::blocked_range<size_t>& range) {
        for (size_t position = range.begin(); position != range.end(); ++position) store(position);
    });
}

size_t GaussianSet::memory_bytes() const {
    return particles_.size() * (sizeof(Particle) + sizeof(Vec3)) + sh_.size() * sizeof(float);
}

bool GaussianSet::bounds(size_t i, float alpha_min, float bound_scale, Box& box) const {
    const Particle& p = particles_[i];
    if (!(p.opacity >= alpha_min)) return false;
    const float radius = std::sqrt(bound_radius_squared(p.opacity, alpha_min, bound_scale));
    const Vec3 half = extents_[i] * radius;
    box.lower = p.mean - half;
    box.upper = p.mean + half;
    return true;
}

}  // namespace splatray
