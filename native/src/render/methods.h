// Particle render methods: each composites the Gaussians along a ray up to its first surface.
#pragma once

#include <limits>

#include "render/compositor.h"

namespace splatray {

// Receives the hits a traversal composites, front to back.
class HitSink {
public:
    virtual ~HitSink() = default;
    // Composites one hit (given in order). Returns false once the ray is saturated.
    virtual bool composite(const GaussianHit& hit) = 0;
    // Transmittance after the hits composited so far.
    virtual float transmittance() const = 0;
};

// Where the previous packet of neighbouring camera rays ended (saturated or met a surface). The k-buffer's
// first pass for the next packet stops there, so that what lies behind an opaque surface is never traversed;
// a ray still unsaturated there goes on with another pass, so the guess changes the speed, never the image.
// The volume march's first slab likewise reaches where the previous ray ended.
struct Horizon {
    // The guess is where the last packet (or ray) ended, a little farther: neighbours' ends differ by a little.
    static constexpr float kMargin = 1.02f;
    float t = std::numeric_limits<float>::infinity();
};

// The kbuffer method's traversal of `count` (1..kPacketSize) rays, shared by the render and its backward
// replay: feeds sinks[i] ray i's hits in compositing order up to its first surface, and returns that surface
// (invalid if the sink saturated first) and the traversals it took. `horizon`, if given, is read as the guess
// for these rays and updated for the next packet.
void traverse_kbuffer(const Scene& scene, const Ray* rays, int count, const RenderSettings& settings,
                      HitSink* const* sinks, SurfaceHit* surfaces, uint32_t* traversals, Horizon* horizon = nullptr);

// Each traces `count` (1..kPacketSize) rays, coherent ones best, and writes one segment per ray.
void trace_kbuffer(const Scene& scene, const Ray* rays, int count, const RenderSettings& settings,
                   GaussianSegment* segments, Horizon* horizon = nullptr);
void trace_exact(const Scene& scene, const Ray* rays, int count, const RenderSettings& settings,
                 GaussianSegment* segments);
void trace_stochastic(const Scene& scene, const Ray* rays, int count, const RenderSettings& settings,
                      GaussianSegment* segments);
void trace_volume(const Scene& scene, const Ray* rays, int count, const RenderSettings& settings,
                  GaussianSegment* segments, Horizon* horizon = nullptr);

// Transmittance in [0,1] through the volume method's density field up to the ray's first surface (returned in
// `surface`, invalid if none); 0 once it falls under transmittance_min.
float volume_transmittance(const Scene& scene, const Ray& ray, const RenderSettings& settings, SurfaceHit& surface);

// `horizon` (for packets of camera rays, kept per image tile) speeds up the k-buffer and the volume march.
inline void trace_gaussians(const Scene& scene, const Ray* rays, int count, const RenderSettings& settings,
                            GaussianSegment* segments, Horizon* horizon = nullptr) {
    switch (settings.method) {
        case Method::exact: return trace_exact(scene, rays, count, settings, segments);
        case Method::kbuffer: return trace_kbuffer(scene, rays, count, settings, segments, horizon);
        case Method::stochastic: return trace_stochastic(scene, rays, count, settings, segments);
        case Method::volume: return trace_volume(scene, rays, count, settings, segments, horizon);
    }
}

}  // namespace splatray
