// Exact method: every hit on the ray, fully sorted. The reference the faster methods are measured against.
#include <algorithm>
#include <vector>

#include "render/methods.h"

namespace splatray {
namespace {

class AllHits final : public HitCollector {
public:
    float add(GaussianHit hit, float tfar) override {
        hits.push_back(hit);
        return tfar;
    }
    std::vector<GaussianHit> hits;
};

GaussianSegment trace_exact_ray(const Scene& scene, const Ray& ray, const RenderSettings& settings) {
    const GaussianResponse response{settings.alpha_min, settings.alpha_max};
    Compositor compositor(scene, ray, settings);
    AllHits collector;
    const GaussianHit before_all = GaussianHit::all_up_to(ray.tnear);
    const SurfaceHit surface = scene.bvh().intersect(ray, before_all, response, collector);
    compositor.segment.traversals = 1;
    std::sort(collector.hits.begin(), collector.hits.end(),
              [](const GaussianHit& a, const GaussianHit& b) { return precedes(a, b); });
    for (const GaussianHit& hit : collector.hits) {
        if (surface.valid() && hit.t >= surface.t) break;
        if (!compositor.add(hit)) return compositor.segment;
    }
    compositor.segment.surface = surface;
    return compositor.segment;
}

}  // namespace

// The reference stays as simple as possible: one ray at a time.
void trace_exact(const Scene& scene, const Ray* rays, int count, const RenderSettings& settings,
                 GaussianSegment* segments) {
    for (int i = 0; i < count; ++i) segments[i] = trace_exact_ray(scene, rays[i], settings);
}

}  // namespace splatray
