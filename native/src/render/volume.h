// The volume method's march (render/volume.cpp), shared by the render and its backward replay
// (train/backward_volume.cpp): both walk the same slabs and steps over the same gathered Gaussians.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "render/methods.h"

namespace splatray {

// One Gaussian's share of the field along a ray: density per unit t of density · exp(-rate² (t - peak)²) for t in
// [enter, exit] (its bounding ellipsoid), zero elsewhere. Its integral over [a, b] (clamped to [enter, exit]) is
// half_mass (erf(rate (b - peak)) - erf(rate (a - peak))).
struct FieldGaussian {
    double peak;
    double rate;       // sqrt(dd / 2), dd the squared length of the whitened direction
    double density;    // at the peak, per unit t: sigma_l exp(-d2 / 2) times the object-space length of a unit t
    double half_mass;  // density sqrt(pi) / (2 rate)
    double enter, exit;
    double cdf;    // erf(rate (t - peak)) at the march's t, clamped to [enter, exit]
    double depth;  // its optical depth over the last step (0 where the step misses its bound)
    Vec3 color;  // lit, as the cloud stores it
    uint32_t instance, index;
    uint32_t tag;          // the observer's, set when the march first steps through it
    GaussianColor shaded;  // `color` with its colour space (for the segment's scene-linear radiance)

    double clamp(double t) const { return std::min(std::max(t, enter), exit); }
    double erf_at(double t) const { return std::erf(rate * (clamp(t) - peak)); }
};

// One step of the march, composited as C += radiance_weight · colored, T *= exp(-optical_depth): the
// emission-absorption solution for properties constant over the step.
struct MarchStep {
    double t0, t1;           // its ends (ray parameter)
    double optical_depth;    // x = the sum of the Gaussians' depths
    double transmittance;    // T in front of it
    double radiance_weight;  // T (1 - e^-x) / x: radiance per unit of optical depth
    Vec3 colored;            // sum of depth · colour over the Gaussians
    Vec3 radiance;           // the ray's radiance after it (C up to and including this step)
    SplitRadiance split;     // `colored` split by colour space
};

// Watches a march step by step (the backward replay).
class MarchObserver {
public:
    virtual ~MarchObserver() = default;
    // A Gaussian the march meets, before its first step (once per Gaussian and ray): the observer may tag it.
    virtual void entered(FieldGaussian& gaussian) = 0;
    // After each step, with each Gaussian's depth over it: the `count` Gaussians from `field` are every one whose
    // bound the step may cross (those with depth 0 have none over it).
    virtual void step(const FieldGaussian* field, size_t count, const MarchStep& step) = 0;
};

// Marches `count` (1..kPacketSize) rays through the density field up to their first surfaces, telling
// observers[i] (if observers is given and it is not null) each step of ray i; without emission only the
// transmittance is kept (shadow rays). Their first slabs are gathered by one packet traversal (neighbouring
// camera rays share the BVH walk), each reaching `horizon` (kept per image tile: where the last packet ended),
// then each ray is marched alone. The render calls it through trace_volume; the slabs change the speed, never
// the steps.
void march_volume(const Scene& scene, const Ray* rays, int count, const RenderSettings& settings,
                  MarchObserver* const* observers, GaussianSegment* segments, Horizon* horizon = nullptr,
                  bool emission = true);

}  // namespace splatray
