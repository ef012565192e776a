// The one place that talks to Embree: a two-level BVH of instanced Gaussian clouds and triangle meshes.
// Embree 3 and 4 differ only inside bvh.cpp.
#pragma once

#include <atomic>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <memory>
#include <vector>

#include "math/vec.h"
#include "scene/gaussians.h"

namespace splatray {

constexpr uint32_t kInvalidId = 0xffffffffu;
// Rays traced together: 8 suits AVX2's width; Embree splits or emulates packets on narrower machines.
constexpr int kPacketSize = 8;

// A Gaussian met by a ray at its peak response.
// The index comes first and the peak right after it, so that on a little-endian machine the two read as one
// 64-bit order key, the peak's bits high: the k-buffer's sorts compare keys without assembling them.
struct GaussianHit {
    uint32_t index;
    float t;
    float alpha;
    uint32_t instance;

    // Precedes every hit peaking beyond t and follows every hit at or before it: where a traversal resumes.
    static GaussianHit all_up_to(float t) { return GaussianHit{kInvalidId, t, 0, kInvalidId}; }
};
static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__ && offsetof(GaussianHit, t) == sizeof(uint32_t),
              "order_key reads index and t as one little-endian 64-bit integer");

// Hits are ordered by peak, ties broken by index then instance, so that passes never repeat or skip one.
// Only positive peaks are ever collected (beyond the ray's origin), and positive floats' bits order as integers:
// one 64-bit compare does what three float and integer compares would, without their branches.
inline uint64_t order_key(const GaussianHit& h) {
    uint64_t key;
    std::memcpy(&key, &h, sizeof key);
    return key;
}
inline bool precedes(const GaussianHit& a, const GaussianHit& b) {
    const uint64_t ka = order_key(a), kb = order_key(b);
    return ka < kb || (ka == kb && a.instance < b.instance);
}

// Receives the Gaussians a traversal meets (in BVH order) and may pull in the ray's far end.
class HitCollector {
public:
    virtual ~HitCollector() = default;
    // Returns the far end the ray may keep (<= tfar).
    virtual float add(GaussianHit hit, float tfar) = 0;
};

struct GaussianResponse {
    GaussianResponse(float alpha_min_, float alpha_max_)
        : alpha_min(alpha_min_), alpha_max(alpha_max_), log_alpha_min(std::log(alpha_min_) - 1e-6f) {}
    float alpha_min;
    float alpha_max;
    float log_alpha_min;  // slightly generous: the exact test on alpha follows
};

// What a traversal reports of the Gaussians it meets.
enum class GaussianQuery {
    // Each Gaussian with its peak in (after, tfar) and alpha >= alpha_min, at its peak (the particle methods).
    peak,
    // Each Gaussian whose bounding ellipsoid (the one its box is built around) the interval (tnear, tfar)
    // crosses, at the t where the ray enters it (tnear if it entered before tnear, else strictly after tnear: a
    // traversal that starts where the previous one ended knows which Gaussians that one already reported), alpha
    // its opacity clamped to alpha_max; `after` is not used. A collector that pulls the far end in to the t it is given makes this a closest-entry query.
    overlap,
};

struct SurfaceHit {
    float t = 0;
    uint32_t instance = kInvalidId;
    uint32_t triangle = kInvalidId;
    float u = 0, v = 0;
    Vec3 geometric_normal;  // world space, unnormalised
    bool valid() const { return instance != kInvalidId; }
};

struct Ray {
    Vec3 origin, direction;
    float tnear, tfar;
    uint32_t seed = 0;  // per-sample randomness for stochastic methods
    // Where the ray begins (the camera's clip start, else its origin): a Gaussian it starts inside is seen by the
    // part of its profile beyond this t (inside_alpha), whatever tnear later passes resume from.
    float start = 0;
};

// While one lives on a thread, the traversals of that thread end at once (their rays cut short) when `cancelled`
// is set: render_tiles opens one per task, so that a cancel reaches into a traversal of a million candidates.
class CancelScope {
public:
    explicit CancelScope(const std::atomic<bool>* cancelled);
    ~CancelScope();
    CancelScope(const CancelScope&) = delete;
    CancelScope& operator=(const CancelScope&) = delete;

private:
    const std::atomic<bool>* previous_;
};

// Clouds of at least this many Gaussians are built by Embree's quick build (see add_cloud_prototype).
constexpr size_t kQuickBuildGaussians = 2'000'000;

class Bvh {
public:
    // quick_build: Embree's fast build (a Morton-code BVH) in place of its best, for a BVH traced only briefly
    // before it is rebuilt (a training step's).
    explicit Bvh(bool quick_build = false);
    ~Bvh();
    Bvh(const Bvh&) = delete;
    Bvh& operator=(const Bvh&) = delete;

    // Prototypes are built once and instanced any number of times. Clouds of kQuickBuildGaussians or more get
    // the quick build, for its memory.
    uint32_t add_cloud_prototype(const GaussianSet& set, float alpha_min, float bound_scale);
    uint32_t add_mesh_prototype(const float* vertices, size_t vertex_count, const uint32_t* triangles,
                                size_t triangle_count);
    // Instance ids are dense, in the order of these calls. Surface instances (meshes) also enter the
    // surfaces-only scene that blocked_by_surfaces() queries.
    uint32_t add_instance(uint32_t prototype, const Affine& object_to_world, bool surface);
    // Moves an instance; the next commit() rebuilds the top level only.
    void set_instance_transform(uint32_t instance, const Affine& object_to_world);
    void commit();

    // Traces 1..kPacketSize rays together (coherent rays share the BVH walk and each particle read).
    // For each ray: the closest triangle, and every Gaussian the query selects goes to its collector.
    // `after` excludes hits at or before a hit already handled (pass its hit, or t = tnear and ids kInvalidId).
    void intersect(int count, const Ray* rays, const GaussianHit* after, const GaussianResponse& response,
                   HitCollector* const* collectors, SurfaceHit* surfaces,
                   GaussianQuery query = GaussianQuery::peak) const;
    SurfaceHit intersect(const Ray& ray, const GaussianHit& after, const GaussianResponse& response,
                         HitCollector& collector, GaussianQuery query = GaussianQuery::peak) const {
        HitCollector* collectors[1] = {&collector};
        SurfaceHit surface;
        intersect(1, &ray, &after, response, collectors, &surface, query);
        return surface;
    }

    // World-space box around everything in the scene (empty before commit or without geometry).
    Box bounds() const;

    // Transmittance in (0,1] along the ray through the Gaussians, 0 if a triangle blocks it.
    float transmittance(const Ray& ray, const GaussianResponse& response, float transmittance_min) const;
    // Whether a triangle lies on the ray (the Gaussians are ignored).
    bool blocked_by_surfaces(const Ray& ray) const;

private:
    struct Impl;
    std::unique_ptr<Impl> impl_;
};

}  // namespace splatray
