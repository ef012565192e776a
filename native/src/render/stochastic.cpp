// Stochastic method: each Gaussian hit is accepted with probability alpha, and the ray stops at the nearest
// accepted one, found by a single closest-hit traversal. In expectation this is exactly the front-to-back
// composite, so it converges with samples; one sample costs one traversal and no sorting.
#include <algorithm>
#include <optional>

#include "render/methods.h"

namespace splatray {
namespace {

uint32_t mix(uint32_t x) {
    x ^= x >> 16; x *= 0x21f0aaadU; x ^= x >> 15; x *= 0x735a2d97U; x ^= x >> 15;
    return x;
}

// The uniform number deciding whether this ray accepts this Gaussian: fixed per (ray, Gaussian), so the
// decision does not depend on the order Embree meets the Gaussians in.
float acceptance(uint32_t ray_seed, const GaussianHit& hit) {
    return float(mix(ray_seed ^ mix(hit.index * 0x9e3779b9U + hit.instance)) >> 8) * (1.0f / 16777216.0f);
}

class NearestAccepted final : public HitCollector {
public:
    explicit NearestAccepted(uint32_t seed) : seed_(seed) {}
    float add(GaussianHit hit, float tfar) override {
        if (acceptance(seed_, hit) >= hit.alpha) return tfar;
        if (!found || precedes(hit, nearest)) nearest = hit;
        found = true;
        return std::min(tfar, nearest.t);
    }
    GaussianHit nearest{};
    bool found = false;

private:
    uint32_t seed_;
};

}  // namespace

void trace_stochastic(const Scene& scene, const Ray* rays, int count, const RenderSettings& settings,
                      GaussianSegment* segments) {
    const GaussianResponse response{settings.alpha_min, settings.alpha_max};
    std::optional<NearestAccepted> collectors[kPacketSize];
    HitCollector* generic[kPacketSize];
    GaussianHit after[kPacketSize];
    SurfaceHit surfaces[kPacketSize];
    for (int i = 0; i < count; ++i) {
        generic[i] = &collectors[i].emplace(rays[i].seed);
        after[i] = GaussianHit::all_up_to(rays[i].tnear);
    }
    scene.bvh().intersect(count, rays, after, response, generic, surfaces);
    for (int i = 0; i < count; ++i) {
        GaussianSegment& segment = segments[i];
        segment = GaussianSegment{};
        segment.traversals = 1;
        const NearestAccepted& c = *collectors[i];
        if (c.found && !(surfaces[i].valid() && surfaces[i].t <= c.nearest.t)) {
            // The accepted Gaussian is opaque for this sample: its colour, all of the pixel.
            Compositor compositor(scene, rays[i], settings);
            const GaussianHit opaque{c.nearest.index, c.nearest.t, 1.0f, c.nearest.instance};
            compositor.add(opaque);
            segment = compositor.segment;
            segment.traversals = 1;
            segment.transmittance = 0;
        } else {
            segment.surface = surfaces[i];
        }
    }
}

}  // namespace splatray
