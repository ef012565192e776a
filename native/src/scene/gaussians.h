// A set of Gaussian particles in object space, in the form the tracer evaluates them.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "math/vec.h"

namespace splatray {

// What a ray needs of one Gaussian: whitening maps object space to the unit-sphere space of the particle.
// One cache line each: a ray's particle reads are scattered, and a read that straddles two lines costs two misses.
struct alignas(64) Particle {
    Mat3 whitening;       // S^-1 R^T
    Vec3 mean;
    float opacity;
    float log_opacity;    // lets a ray reject the particle before computing exp()
    float log_density;    // the volume method's log peak density at density_scale 1 (log_peak_density)
    bool float_profile;   // whether ray_profile_float resolves it: its scales within kFloatProfileAspect
};

// The volume method's peak density (per unit of object-space length, at density_scale 1) of a Gaussian with
// opacity o and scales s: sigma = -ln(1 - min(o, kDensityOpacityMax)) / (sqrt(2 pi) (s_x s_y s_z)^(1/3)).
// Seen through its centre, the sphere of the same volume then absorbs exactly its alpha: optical depth
// sigma sqrt(2 pi) s = -ln(1 - o), so a 3DGS scene renders as the density field closest to its particles.
// The clamp keeps a file's opacity 1 finite; high, because a flat Gaussian's depth through its thin axis is a fraction
// of its sphere's, and a lower clamp kept such a disc from ever covering a surface (docs/training.md).
constexpr float kDensityOpacityMax = 0.9999f;
// One logarithm, of optical_depth^3 / (s_x s_y s_z): in double, whose range holds it for any float scales.
inline float log_peak_density(float opacity, Vec3 scales) {
    const double optical_depth = -std::log1p(-double(std::min(opacity, kDensityOpacityMax)));
    const double volume = double(scales.x) * double(scales.y) * double(scales.z);
    return float(std::log(optical_depth * optical_depth * optical_depth / volume) / 3.0 -
                 0.5 * std::log(2.0 * 3.14159265358979323846));
}

// A Gaussian's response along the ray o + t d: exp(-(d2 + dd (t - peak)^2) / 2).
// In double: for needle-thin Gaussians the whitened origin and direction are huge and nearly parallel, and
// o + t d cancels catastrophically in float. Branch-free, so that a packet's rays vectorise.
struct RayProfile {
    double peak;  // t of the maximum response
    double d2;    // squared Mahalanobis distance there
    double dd;    // squared length of the whitened direction: the profile's inverse variance along t
};

inline RayProfile ray_profile(const Particle& p, float ox, float oy, float oz, float dx, float dy, float dz) {
    const Mat3& w = p.whitening;
    const double x = double(ox) - p.mean.x, y = double(oy) - p.mean.y, z = double(oz) - p.mean.z;
    double o[3], d[3];
    for (int r = 0; r < 3; ++r) {
        o[r] = w.m[r][0] * x + w.m[r][1] * y + w.m[r][2] * z;
        d[r] = w.m[r][0] * double(dx) + w.m[r][1] * double(dy) + w.m[r][2] * double(dz);
    }
    const double dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    const double peak = -(o[0] * d[0] + o[1] * d[1] + o[2] * d[2]) / dd;
    const double c[3] = {o[0] + d[0] * peak, o[1] + d[1] * peak, o[2] + d[2] * peak};
    return {peak, c[0] * c[0] + c[1] * c[1] + c[2] * c[2], dd};
}

// The same in float, eight rays to an AVX2 register where ray_profile fills four: the particle methods' hot loop,
// for the Gaussians whose largest scale is at most kFloatProfileAspect times their smallest (85% of the seal's;
// the others keep ray_profile). The ray is first moved, in double, to its closest approach to the mean, so that
// what float whitens is the offset from the mean, within the bound's reach (about 6 of the largest scale), not
// the distance to the camera, whose rounding would swamp a thin Gaussian's width. The rounding of that offset
// (a relative 6e-8) is then amplified by at most 6 aspect whitened, and o + t d cancels to within a few such
// roundings: under 1e-4 in sqrt(d2) at the aspect's limit, a few 1e-5 in alpha
// (docs/bench_hot_path.md compares the images).
constexpr float kFloatProfileAspect = 64;

struct RayProfileFloat {
    float peak, d2, dd;
};

inline RayProfileFloat ray_profile_float(const Particle& p, float ox, float oy, float oz, float dx, float dy,
                                         float dz) {
    // Where along the ray to move its origin need not be exact (an error moves it along the ray, which changes
    // nothing the profile measures), but the move itself must be, in double.
    const float approach = -((ox - p.mean.x) * dx + (oy - p.mean.y) * dy + (oz - p.mean.z) * dz) /
                           (dx * dx + dy * dy + dz * dz);
    const float offset[3] = {float(double(ox) - p.mean.x + double(dx) * approach),
                             float(double(oy) - p.mean.y + double(dy) * approach),
                             float(double(oz) - p.mean.z + double(dz) * approach)};
    const Mat3& w = p.whitening;
    float o[3], d[3];
    for (int r = 0; r < 3; ++r) {
        o[r] = w.m[r][0] * offset[0] + w.m[r][1] * offset[1] + w.m[r][2] * offset[2];
        d[r] = w.m[r][0] * dx + w.m[r][1] * dy + w.m[r][2] * dz;
    }
    const float dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    const float peak = -(o[0] * d[0] + o[1] * d[1] + o[2] * d[2]) / dd;
    const float c[3] = {o[0] + d[0] * peak, o[1] + d[1] * peak, o[2] + d[2] * peak};
    return {approach + peak, c[0] * c[0] + c[1] * c[1] + c[2] * c[2], dd};
}

// Beyond this many standard deviations of its profile along a ray, a Gaussian lies wholly ahead of the ray's
// start, and the ray sees its peak alpha (the share behind, erfc(6 / sqrt 2) / 2 = 1e-9, is below float precision).
constexpr double kWhollyAheadSigmas = 6;

// Squared Mahalanobis radius of a Gaussian's bound: beyond sqrt(2 ln(opacity / alpha_min)) its alpha stays
// under alpha_min; bound_scale scales it.
inline float bound_radius_squared(float opacity, float alpha_min, float bound_scale) {
    return bound_scale * bound_scale * 2.0f * std::log(std::max(opacity / alpha_min, 1.0f));
}

struct Box {
    Vec3 lower, upper;
};

// Embree asserts, aborting the process, on a ray whose origin or direction has a component beyond FLT_LARGE
// (1.844e18), and silently leaves out primitives whose bounds reach beyond it: whatever is traced stays within
// +-kMaxCoordinate (about 100 light years in metres), which every public entry point checks.
constexpr float kMaxCoordinate = 1e18f;
// A Gaussian's bound spans at most this many scales around its mean for any alpha_min and bound_scale in their
// ranges: sqrt(2 ln(1 / 1e-12)) * 4 = 29.7.
constexpr float kMaxBoundSigmas = 32;

inline bool within_reach(Vec3 p) {
    return std::fabs(p.x) <= kMaxCoordinate && std::fabs(p.y) <= kMaxCoordinate && std::fabs(p.z) <= kMaxCoordinate;
}

// Whether a Gaussian's every possible bound lies within reach (false for non-finite values).
inline bool traceable(Vec3 mean, Vec3 scales) {
    const float reach = kMaxBoundSigmas * std::max({std::fabs(scales.x), std::fabs(scales.y), std::fabs(scales.z)});
    return within_reach(mean + Vec3(reach, reach, reach)) && within_reach(mean - Vec3(reach, reach, reach));
}

class GaussianSet {
public:
    // Arrays as in DESIGN.md: means (n,3), scales (n,3) linear, rotations (n,4) unit wxyz, opacities (n), sh (n,K,3).
    // spatial_order stores the Gaussians in morton_order, so that a ray's reads stay in cache (5-10 % of a
    // render); without it they keep the caller's order. Everything below is by storage position. Throws
    // std::invalid_argument for a Gaussian that is not traceable().
    GaussianSet(size_t n, const float* means, const float* scales, const float* rotations, const float* opacities,
                const float* sh, int sh_degree, bool spatial_order = true);

    size_t size() const { return particles_.size(); }
    // Whether storage positions may differ from the caller's indices.
    bool spatially_ordered() const { return spatially_ordered_; }
    // Whether the colours are display-referred (sRGB-encoded, as 3DGS trains them on photos) or scene-linear:
    // a ray's composite of display-referred Gaussians is sRGB-decoded into the light transport.
    bool display_referred() const { return display_referred_; }
    void set_display_referred(bool display_referred) { display_referred_ = display_referred; }
    int sh_degree() const { return sh_degree_; }
    int sh_count() const { return (sh_degree_ + 1) * (sh_degree_ + 1); }
    const Particle& particle(size_t i) const { return particles_[i]; }
    const float* sh(size_t i) const { return sh_.data() + i * 3 * sh_count(); }
    size_t memory_bytes() const;

    // A box around every possible bound of every Gaussian (within reach: the constructor checks).
    const Box& reach() const { return reach_; }

    // Box around the ellipsoid beyond which the Gaussian's alpha stays under alpha_min, scaled by bound_scale.
    // Returns false when the Gaussian can never reach alpha_min (it is then left out of the BVH).
    bool bounds(size_t i, float alpha_min, float bound_scale, Box& box) const;

private:
    std::vector<Particle> particles_;
    std::vector<Vec3> extents_;  // per particle: half extents along x, y, z of its unit-radius ellipsoid
    std::vector<float> sh_;
    Box reach_;
    int sh_degree_;
    bool spatially_ordered_;
    bool display_referred_ = true;
};

// The stable order (coincident points keep theirs) of n points (n,3) along a 30-bit Morton curve of their bounds.
std::vector<uint32_t> morton_order(size_t n, const float* points);

}  // namespace splatray
