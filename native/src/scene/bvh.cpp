#include "scene/bvh.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include "math/simd.h"

#if SPLATRAY_EMBREE_MAJOR >= 4
#include <embree4/rtcore.h>
using EmbreeContext = RTCRayQueryContext;
#else
#include <embree3/rtcore.h>
using EmbreeContext = RTCIntersectContext;
#endif

namespace splatray {
namespace {

// Embree hands this back to the Gaussian callbacks: its first member is Embree's own context.
// Per-ray data is indexed by the ray's id: Embree may reorder a packet's rays when it calls back.
struct TraceContext {
    EmbreeContext embree;
    const GaussianResponse* response;
    // intersect: each ray's hits after its `after` go to its collector
    const GaussianHit* after;
    HitCollector* const* collectors;
    const float* starts;  // each ray's start (Ray::start)
    const std::atomic<bool>* cancelled;  // CancelScope::current() when the traversal began
    GaussianQuery query;
    // transmittance: the product so far, and where to stop
    float transmittance;
    float transmittance_min;
};

struct CloudGeometry {
    const GaussianSet* set;
    float alpha_min;
    float bound_scale;
};

// The Embree 3 / Embree 4 differences, all of them: how a query gets its context.
thread_local const std::atomic<bool>* tls_cancelled = nullptr;

void init_context(TraceContext& context) {
#if SPLATRAY_EMBREE_MAJOR >= 4
    rtcInitRayQueryContext(&context.embree);
#else
    rtcInitIntersectContext(&context.embree);
#endif
    context.cancelled = tls_cancelled;
}

bool cancelled(const TraceContext& context) {
    return context.cancelled != nullptr && context.cancelled->load(std::memory_order_relaxed);
}

void intersect1(RTCScene scene, TraceContext& context, RTCRayHit& rayhit) {
#if SPLATRAY_EMBREE_MAJOR >= 4
    RTCIntersectArguments arguments;
    rtcInitIntersectArguments(&arguments);
    arguments.context = &context.embree;
    rtcIntersect1(scene, &rayhit, &arguments);
#else
    rtcIntersect1(scene, &context.embree, &rayhit);
#endif
}

// Packets hold neighbouring camera rays, so Embree's coherent traversal suits them, except that it drops a ray
// whose interval is empty, and a pass that resumes at a composited hit can pull a ray's far end in to its own
// start (a run of equal peaks, ordered by index, then continues at that t): such passes stay incoherent.
void intersect8(const int* valid, RTCScene scene, TraceContext& context, RTCRayHit8& packet, bool coherent) {
#if SPLATRAY_EMBREE_MAJOR >= 4
    RTCIntersectArguments arguments;
    rtcInitIntersectArguments(&arguments);
    arguments.context = &context.embree;
    if (coherent) arguments.flags = RTC_RAY_QUERY_FLAG_COHERENT;
    rtcIntersect8(valid, scene, &packet, &arguments);
#else
    if (coherent) context.embree.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
    rtcIntersect8(valid, scene, &context.embree, &packet);
#endif
}

void occluded1(RTCScene scene, TraceContext& context, RTCRay& ray) {
#if SPLATRAY_EMBREE_MAJOR >= 4
    RTCOccludedArguments arguments;
    rtcInitOccludedArguments(&arguments);
    arguments.context = &context.embree;
    rtcOccluded1(scene, &ray, &arguments);
#else
    rtcOccluded1(scene, &context.embree, &ray);
#endif
}

// Alpha of a peak whose log_alpha passed response.log_alpha_min (tested first: most candidates fail it, and then
// no exp is taken); it may still fall under alpha_min, which the caller tests.
inline float peak_alpha(float log_alpha, const GaussianResponse& response) {
    return std::min(response.alpha_max, std::exp(log_alpha));  // finite: log_alpha is bounded below
}

constexpr float kWhollyAheadSigmasSquared = float(kWhollyAheadSigmas * kWhollyAheadSigmas);

// Whether a Gaussian whose peak lies `ahead` of a ray's start, with profile width dd, lies wholly ahead of it:
// the ray then sees its peak alpha. Without a branch: it is asked of every candidate hit.
inline bool wholly_ahead(float ahead, float dd) {
    return (ahead > 0) & (ahead * ahead * dd >= kWhollyAheadSigmasSquared);
}

// A ray that starts inside a Gaussian, one not wholly_ahead (docs/rendering_model.md), sees the share f of its
// optical depth that lies beyond the start, f = erfc(-(peak - start) sqrt(dd) / sqrt 2) / 2: alpha = 1 - (1 - peak
// alpha)^f, at the start when the peak lies behind it. Continuous as the start crosses the peak, and the volume
// method's density through the same Gaussian gives the same alpha.
inline void inside_alpha(double peak, double dd, float start, float& t, float& alpha) {
    const double share = 0.5 * std::erfc(-(peak - double(start)) * std::sqrt(dd) * 0.70710678118654752);
    alpha = float(-std::expm1(share * std::log1p(-double(alpha))));
    t = std::max(t, std::nextafter(start, std::numeric_limits<float>::infinity()));
}

void cloud_bounds(const RTCBoundsFunctionArguments* args) {
    const auto* geometry = static_cast<const CloudGeometry*>(args->geometryUserPtr);
    Box box;
    RTCBounds* out = args->bounds_o;
    if (!geometry->set->bounds(args->primID, geometry->alpha_min, geometry->bound_scale, box)) {
        // An empty box: Embree leaves the primitive out of the BVH.
        out->lower_x = out->lower_y = out->lower_z = std::numeric_limits<float>::infinity();
        out->upper_x = out->upper_y = out->upper_z = -std::numeric_limits<float>::infinity();
        return;
    }
    out->lower_x = box.lower.x; out->lower_y = box.lower.y; out->lower_z = box.lower.z;
    out->upper_x = box.upper.x; out->upper_y = box.upper.y; out->upper_z = box.upper.z;
}

// Up to this many rays reach a callback together.
constexpr unsigned kMaxCallbackRays = 16;

// ray_profile and ray_profile_float as types, so that packet_profiles inlines them (through a function pointer it
// would call them ray by ray).
struct InDouble {
    RayProfile operator()(const Particle& p, float ox, float oy, float oz, float dx, float dy, float dz) const {
        return ray_profile(p, ox, oy, oz, dx, dy, dz);
    }
};
struct InFloat {
    RayProfileFloat operator()(const Particle& p, float ox, float oy, float oz, float dx, float dy, float dz) const {
        return ray_profile_float(p, ox, oy, oz, dx, dy, dz);
    }
};

// A Gaussian's profile along each ray of a packet, handed to store(i, profile) for ray i in one loop that
// vectorises across the rays (compiled for x86-64-v3 and baseline by the callbacks' SPLATRAY_SIMD_CLONES; 6-9 % of
// a seal render). `profile` is InDouble or InFloat. Returns the number of rays, at most kMaxCallbackRays.
//
// Embree lays a packet out field by field, `width` rays each (org_x, org_y, org_z, tnear, dir_x, ...). Read through
// size_t offsets, each field's rays are contiguous to the compiler (RTCRayN_org_x's unsigned index arithmetic might
// wrap, which turns each load into an insert, ray by ray: 7 % of a seal render), and for a full packet the loop's
// length is a constant.
template <typename Profile, typename Store>
SPLATRAY_INLINE unsigned packet_profiles(const Particle& p, const RTCRayN* rays, unsigned width, Profile profile,
                                         Store store) {
    const float* fields = reinterpret_cast<const float*>(rays);
    const auto each_ray = [&](size_t stride, size_t count) {
        for (size_t i = 0; i < count; ++i)
            store(i, profile(p, fields[i], fields[stride + i], fields[2 * stride + i], fields[4 * stride + i],
                             fields[5 * stride + i], fields[6 * stride + i]));
    };
    const unsigned count = std::min(width, kMaxCallbackRays);
    if (width == unsigned(kPacketSize))
        each_ray(kPacketSize, kPacketSize);
    else
        each_ray(width, count);
    return count;
}

// Each ray's peak, profile width and log alpha at the peak (log(opacity * response) there): in float where that
// resolves the Gaussian (Particle::float_profile).
struct PacketPeaks {
    float peaks[kMaxCallbackRays], dds[kMaxCallbackRays], log_alphas[kMaxCallbackRays];

    SPLATRAY_INLINE unsigned evaluate(const Particle& p, const RTCRayN* rays, unsigned width) {
        const auto store = [&](size_t i, const auto& profile) {
            peaks[i] = float(profile.peak);
            dds[i] = float(profile.dd);
            log_alphas[i] = p.log_opacity - float(0.5f * profile.d2);
        };
        return p.float_profile ? packet_profiles(p, rays, width, InFloat(), store)
                               : packet_profiles(p, rays, width, InDouble(), store);
    }
};

// Moves ray i's far end in to `pulled_in` if that is nearer (the collector's answer).
inline void pull_in(const RTCIntersectFunctionNArguments* args, unsigned i, float pulled_in) {
    RTCRayN* rays = RTCRayHitN_RayN(args->rayhit, args->N);
    RTCHitN* hits = RTCRayHitN_HitN(args->rayhit, args->N);
    float& tfar = RTCRayN_tfar(rays, args->N, i);
    if (pulled_in < tfar) {
        // The far end moved in front of any triangle found so far: that triangle is no longer this pass's hit.
        tfar = pulled_in;
        RTCHitN_geomID(hits, args->N, i) = RTC_INVALID_GEOMETRY_ID;
        RTCHitN_instID(hits, args->N, i, 0) = RTC_INVALID_GEOMETRY_ID;
    }
}

// GaussianQuery::overlap: every Gaussian whose bound the ray's interval crosses, reported where the ray enters it.
SPLATRAY_SIMD_CLONES void cloud_overlap(const RTCIntersectFunctionNArguments* args, TraceContext* context,
                                        const CloudGeometry& geometry, const Particle& p) {
    RTCRayN* rays = RTCRayHitN_RayN(args->rayhit, args->N);
    RayProfile profiles[kMaxCallbackRays];
    const unsigned n = packet_profiles(p, rays, args->N, InDouble(),
                                       [&](size_t i, const RayProfile& profile) { profiles[i] = profile; });
    const double radius2 = bound_radius_squared(p.opacity, geometry.alpha_min, geometry.bound_scale);
    for (unsigned i = 0; i < n; ++i) {
        // The bound is [peak - h, peak + h], h² = slack / dd: it crosses (tnear, tfar) where the peak's distance
        // e from the interval is under h, e² dd < slack, tested before any square root (most candidates miss);
        // generously, so that the exact test below alone decides at the bound's ends.
        const double peak = profiles[i].peak, dd = profiles[i].dd;
        const double slack = radius2 - profiles[i].d2;
        const float tnear = RTCRayN_tnear(rays, args->N, i), tfar = RTCRayN_tfar(rays, args->N, i);
        const double gap = std::max({double(tnear) - peak, peak - double(tfar), 0.0});
        if (!args->valid[i] || !(slack >= 0) || !(gap * gap * dd <= slack * (1 + 1e-9))) continue;
        const double half = std::sqrt(slack / dd), enter = peak - half;
        if (!(enter < tfar && peak + half > tnear)) continue;  // the exact test, at the bound's ends
        // tnear exactly where the bound was entered before tnear, strictly after it otherwise (even where the
        // entry rounds to tnear): a gather that starts where the previous one ended tells the Gaussians it had.
        const float t_enter =
            enter < double(tnear) ? tnear
                                  : std::max(float(enter), std::nextafter(tnear, std::numeric_limits<float>::infinity()));
        const float alpha = std::min(context->response->alpha_max, p.opacity);
        const GaussianHit hit{args->primID, t_enter, alpha, args->context->instID[0]};
        pull_in(args, i, context->collectors[RTCRayN_id(rays, args->N, i)]->add(hit, tfar));
    }
}

SPLATRAY_SIMD_CLONES void cloud_intersect(const RTCIntersectFunctionNArguments* args) {
    auto* context = reinterpret_cast<TraceContext*>(args->context);
    const auto* geometry = static_cast<const CloudGeometry*>(args->geometryUserPtr);
    const Particle& p = geometry->set->particle(args->primID);  // read once for every ray of a packet
    RTCRayN* rays = RTCRayHitN_RayN(args->rayhit, args->N);
    if (cancelled(*context)) {  // an empty interval ends the traversal
        for (unsigned i = 0; i < std::min(args->N, kMaxCallbackRays); ++i)
            if (args->valid[i]) pull_in(args, i, RTCRayN_tnear(rays, args->N, i));
        return;
    }
    if (context->query == GaussianQuery::overlap) return cloud_overlap(args, context, *geometry, p);
    PacketPeaks packet;
    const unsigned n = packet.evaluate(p, rays, args->N);
    const float *peaks = packet.peaks, *dds = packet.dds, *log_alphas = packet.log_alphas;
    const GaussianResponse& response = *context->response;
    // The rays whose peak may count, found without a branch per ray (a quarter of them pass, unpredictably). This
    // loop stays as lean as it is: a test it gains costs every lane of every callback, where the candidates' loop
    // below sees a sixth of them (the test of the start, made here, cost 4% of a seal render's instructions).
    uint32_t candidates = 0;
    for (unsigned i = 0; i < n; ++i)
        candidates |= uint32_t((args->valid[i] != 0) & (log_alphas[i] >= response.log_alpha_min) &
                               (peaks[i] <= RTCRayN_tfar(rays, args->N, i))) << i;
    for (; candidates != 0; candidates &= candidates - 1) {
        const unsigned i = unsigned(__builtin_ctz(candidates));
        const unsigned ray = RTCRayN_id(rays, args->N, i);
        float t = peaks[i], alpha = peak_alpha(log_alphas[i], response);
        // Hits lie beyond the start (order_key needs positive t): one the ray starts inside is seen from there.
        const float start = context->starts[ray];
        if (!wholly_ahead(t - start, dds[i])) {
            inside_alpha(peaks[i], dds[i], start, t, alpha);
            if (!(t <= RTCRayN_tfar(rays, args->N, i))) continue;
        }
        if (!(alpha >= response.alpha_min)) continue;
        const GaussianHit hit{args->primID, t, alpha, args->context->instID[0]};
        if (!precedes(context->after[ray], hit)) continue;
        pull_in(args, i, context->collectors[ray]->add(hit, RTCRayN_tfar(rays, args->N, i)));
    }
}

SPLATRAY_SIMD_CLONES void cloud_occluded(const RTCOccludedFunctionNArguments* args) {
    auto* context = reinterpret_cast<TraceContext*>(args->context);
    const auto* geometry = static_cast<const CloudGeometry*>(args->geometryUserPtr);
    const Particle& p = geometry->set->particle(args->primID);
    RTCRayN* ray = args->ray;
    const unsigned n = args->N;
    if (cancelled(*context)) {  // blocked: the traversal ends
        for (unsigned i = 0; i < std::min(n, kMaxCallbackRays); ++i)
            if (args->valid[i]) RTCRayN_tfar(ray, n, i) = -std::numeric_limits<float>::infinity();
        return;
    }
    PacketPeaks packet;
    const unsigned count = packet.evaluate(p, ray, n);
    const float *peaks = packet.peaks, *dds = packet.dds, *log_alphas = packet.log_alphas;
    for (unsigned i = 0; i < count; ++i) {
        if (!args->valid[i]) continue;
        float t = peaks[i];
        float& tfar = RTCRayN_tfar(ray, n, i);
        // Order does not matter for a product: multiply as met, stop once nothing gets through. Only that stop is
        // a blocking hit: Embree 3 reads it from tfar = -inf, Embree 4 from the valid mask, so both are set.
        const GaussianResponse& response = *context->response;
        if (log_alphas[i] >= response.log_alpha_min) {
            float alpha = peak_alpha(log_alphas[i], response);
            const float start = context->starts[RTCRayN_id(ray, n, i)];
            const bool inside = !wholly_ahead(t - start, dds[i]);
            if (inside) inside_alpha(peaks[i], dds[i], start, t, alpha);
            if ((inside || t > RTCRayN_tnear(ray, n, i)) && t < tfar && alpha >= response.alpha_min)
                context->transmittance *= 1.0f - alpha;
        }
        if (context->transmittance < context->transmittance_min)
            tfar = -std::numeric_limits<float>::infinity();
        else
            args->valid[i] = 0;
    }
}

// One device for the process: creating one costs milliseconds, and every scene can share it.
// It is never released, so no scene can outlive it at interpreter exit.
RTCDevice shared_device() {
    static RTCDevice device = [] {
        RTCDevice d = rtcNewDevice(nullptr);
        if (!d) throw std::runtime_error("Embree: cannot create a device");
        return d;
    }();
    return device;
}

RTCRay embree_ray(const Ray& r) {
    RTCRay ray;
    ray.org_x = r.origin.x; ray.org_y = r.origin.y; ray.org_z = r.origin.z;
    ray.dir_x = r.direction.x; ray.dir_y = r.direction.y; ray.dir_z = r.direction.z;
    ray.tnear = r.tnear;
    ray.tfar = r.tfar;
    ray.time = 0;
    ray.mask = 0xffffffffu;
    ray.id = 0;
    ray.flags = 0;
    return ray;
}

}  // namespace

struct Bvh::Impl {
    RTCDevice device = nullptr;
    RTCScene top = nullptr;
    RTCScene surfaces = nullptr;  // the mesh instances alone
    std::vector<RTCScene> prototypes;
    std::vector<std::unique_ptr<CloudGeometry>> clouds;
    std::vector<unsigned> surface_ids;  // per instance: its geometry id in `surfaces`, or kInvalidId
    RTCBuildQuality prototype_quality = RTC_BUILD_QUALITY_HIGH;
    // The top scene holds only instances, attached in order, so Embree's geometry ids are the instance ids.

    void check(const char* what) const {
        const RTCError error = rtcGetDeviceError(device);
        if (error != RTC_ERROR_NONE) throw std::runtime_error(std::string("Embree error ") +
                                                              std::to_string(int(error)) + " in " + what);
    }

    uint32_t add_prototype(RTCGeometry geometry, RTCBuildQuality quality) {
        RTCScene scene = rtcNewScene(device);
        rtcSetSceneBuildQuality(scene, quality);
        // Watertight triangle tests: without it rays slip through shared edges.
        rtcSetSceneFlags(scene, RTC_SCENE_FLAG_ROBUST);
        rtcAttachGeometry(scene, geometry);
        rtcReleaseGeometry(geometry);
        rtcCommitScene(scene);
        check("building a prototype BVH");
        prototypes.push_back(scene);
        return uint32_t(prototypes.size() - 1);
    }
};

Bvh::Bvh(bool quick_build) : impl_(new Impl) {
    impl_->device = shared_device();
    if (quick_build) impl_->prototype_quality = RTC_BUILD_QUALITY_LOW;
    impl_->top = rtcNewScene(impl_->device);
    impl_->surfaces = rtcNewScene(impl_->device);
}

Bvh::~Bvh() {
    for (RTCScene s : impl_->prototypes) rtcReleaseScene(s);
    rtcReleaseScene(impl_->surfaces);
    rtcReleaseScene(impl_->top);
}

uint32_t Bvh::add_cloud_prototype(const GaussianSet& set, float alpha_min, float bound_scale) {
    impl_->clouds.push_back(std::make_unique<CloudGeometry>(CloudGeometry{&set, alpha_min, bound_scale}));
    RTCGeometry geometry = rtcNewGeometry(impl_->device, RTC_GEOMETRY_TYPE_USER);
    rtcSetGeometryUserPrimitiveCount(geometry, unsigned(set.size()));
    rtcSetGeometryUserData(geometry, impl_->clouds.back().get());
    rtcSetGeometryBoundsFunction(geometry, cloud_bounds, nullptr);
    rtcSetGeometryIntersectFunction(geometry, cloud_intersect);
    rtcSetGeometryOccludedFunction(geometry, cloud_occluded);
    rtcCommitGeometry(geometry);
    // A cloud of millions gets Embree's quick (Morton) build whatever was asked, for its memory: in
    // docs/bench_scale.md 123-129 bytes per Gaussian resident at 3M-6M against 175 at 1M (best build), a BVH
    // built three times as fast, the time per ray still within log N.
    return impl_->add_prototype(geometry,
                                set.size() >= kQuickBuildGaussians ? RTC_BUILD_QUALITY_LOW : impl_->prototype_quality);
}

uint32_t Bvh::add_mesh_prototype(const float* vertices, size_t vertex_count, const uint32_t* triangles,
                                 size_t triangle_count) {
    RTCGeometry geometry = rtcNewGeometry(impl_->device, RTC_GEOMETRY_TYPE_TRIANGLE);
    auto* v = static_cast<float*>(rtcSetNewGeometryBuffer(geometry, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3,
                                                          3 * sizeof(float), vertex_count));
    auto* i = static_cast<uint32_t*>(rtcSetNewGeometryBuffer(geometry, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3,
                                                             3 * sizeof(uint32_t), triangle_count));
    impl_->check("allocating mesh buffers");
    std::copy(vertices, vertices + 3 * vertex_count, v);
    std::copy(triangles, triangles + 3 * triangle_count, i);
    rtcCommitGeometry(geometry);
    return impl_->add_prototype(geometry, impl_->prototype_quality);
}

namespace {

void set_transform(RTCGeometry instance, const Affine& object_to_world) {
    float xfm[12];  // column-major 3x4
    for (int c = 0; c < 3; ++c)
        for (int r = 0; r < 3; ++r) xfm[3 * c + r] = object_to_world.linear.m[r][c];
    for (int r = 0; r < 3; ++r) xfm[9 + r] = object_to_world.translation[r];
    rtcSetGeometryTransform(instance, 0, RTC_FORMAT_FLOAT3X4_COLUMN_MAJOR, xfm);
    rtcCommitGeometry(instance);
}

RTCGeometry new_instance(RTCDevice device, RTCScene prototype, const Affine& object_to_world) {
    RTCGeometry instance = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_INSTANCE);
    rtcSetGeometryInstancedScene(instance, prototype);
    set_transform(instance, object_to_world);
    return instance;
}

}  // namespace

uint32_t Bvh::add_instance(uint32_t prototype, const Affine& object_to_world, bool surface) {
    RTCScene scene = impl_->prototypes.at(prototype);
    RTCGeometry instance = new_instance(impl_->device, scene, object_to_world);
    const unsigned id = rtcAttachGeometry(impl_->top, instance);
    rtcReleaseGeometry(instance);
    unsigned surface_id = kInvalidId;
    if (surface) {
        // An Embree geometry belongs to one scene: the surfaces-only scene gets its own instance.
        RTCGeometry copy = new_instance(impl_->device, scene, object_to_world);
        surface_id = rtcAttachGeometry(impl_->surfaces, copy);
        rtcReleaseGeometry(copy);
    }
    impl_->surface_ids.push_back(surface_id);
    impl_->check("adding an instance");
    return id;
}

void Bvh::set_instance_transform(uint32_t instance, const Affine& object_to_world) {
    set_transform(rtcGetGeometry(impl_->top, instance), object_to_world);
    const unsigned surface_id = impl_->surface_ids.at(instance);
    if (surface_id != kInvalidId) set_transform(rtcGetGeometry(impl_->surfaces, surface_id), object_to_world);
    impl_->check("moving an instance");
}

void Bvh::commit() {
    rtcCommitScene(impl_->top);
    rtcCommitScene(impl_->surfaces);
    impl_->check("building the BVH");
}

namespace {

SurfaceHit surface_hit(float tfar, unsigned geom_id, unsigned inst_id, unsigned prim_id, float u, float v, Vec3 ng) {
    SurfaceHit surface;
    if (geom_id == RTC_INVALID_GEOMETRY_ID) return surface;
    surface.t = tfar;
    surface.instance = inst_id;
    surface.triangle = prim_id;
    surface.u = u;
    surface.v = v;
    surface.geometric_normal = ng;
    return surface;
}

}  // namespace

CancelScope::CancelScope(const std::atomic<bool>* cancelled) : previous_(tls_cancelled) { tls_cancelled = cancelled; }
CancelScope::~CancelScope() { tls_cancelled = previous_; }

void Bvh::intersect(int count, const Ray* rays, const GaussianHit* after, const GaussianResponse& response,
                    HitCollector* const* collectors, SurfaceHit* surfaces, GaussianQuery query) const {
    TraceContext context;
    init_context(context);
    context.response = &response;
    context.after = after;
    context.collectors = collectors;
    context.query = query;
    float starts[kPacketSize];
    for (int i = 0; i < std::min(count, kPacketSize); ++i) starts[i] = rays[i].start;
    context.starts = starts;
    if (count == 1) {
        RTCRayHit rayhit;
        rayhit.ray = embree_ray(rays[0]);
        rayhit.hit.geomID = RTC_INVALID_GEOMETRY_ID;
        rayhit.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
        intersect1(impl_->top, context, rayhit);
        const RTCHit& h = rayhit.hit;
        surfaces[0] = surface_hit(rayhit.ray.tfar, h.geomID, h.instID[0], h.primID, h.u, h.v,
                                  Vec3(h.Ng_x, h.Ng_y, h.Ng_z));
        return;
    }
    if (count < 1 || count > kPacketSize) throw std::invalid_argument("ray packets hold 1 to kPacketSize rays");
    alignas(32) RTCRayHit8 packet;
    alignas(32) int valid[kPacketSize];
    for (int i = 0; i < kPacketSize; ++i) {
        const RTCRay single = embree_ray(rays[std::min(i, count - 1)]);
        valid[i] = i < count ? -1 : 0;
        packet.ray.org_x[i] = single.org_x; packet.ray.org_y[i] = single.org_y; packet.ray.org_z[i] = single.org_z;
        packet.ray.dir_x[i] = single.dir_x; packet.ray.dir_y[i] = single.dir_y; packet.ray.dir_z[i] = single.dir_z;
        packet.ray.tnear[i] = single.tnear;
        packet.ray.tfar[i] = single.tfar;
        packet.ray.time[i] = 0;
        packet.ray.mask[i] = single.mask;
        packet.ray.id[i] = unsigned(i);
        packet.ray.flags[i] = 0;
        packet.hit.geomID[i] = RTC_INVALID_GEOMETRY_ID;
        packet.hit.instID[0][i] = RTC_INVALID_GEOMETRY_ID;
    }
    const bool resumes = std::any_of(after, after + count, [](const GaussianHit& h) { return h.instance != kInvalidId; });
    intersect8(valid, impl_->top, context, packet, !resumes);
    const RTCHit8& h = packet.hit;
    for (int i = 0; i < count; ++i)
        surfaces[i] = surface_hit(packet.ray.tfar[i], h.geomID[i], h.instID[0][i], h.primID[i], h.u[i], h.v[i],
                                  Vec3(h.Ng_x[i], h.Ng_y[i], h.Ng_z[i]));
}

Box Bvh::bounds() const {
    RTCBounds b;
    rtcGetSceneBounds(impl_->top, &b);
    return Box{Vec3(b.lower_x, b.lower_y, b.lower_z), Vec3(b.upper_x, b.upper_y, b.upper_z)};
}

float Bvh::transmittance(const Ray& r, const GaussianResponse& response, float transmittance_min) const {
    TraceContext context;
    init_context(context);
    context.response = &response;
    context.transmittance = 1.0f;
    context.transmittance_min = transmittance_min;
    context.starts = &r.start;
    RTCRay ray = embree_ray(r);
    occluded1(impl_->top, context, ray);
    // A triangle (or the product falling under the minimum) sets tfar to -inf.
    return ray.tfar == -std::numeric_limits<float>::infinity() ? 0.0f : context.transmittance;
}

bool Bvh::blocked_by_surfaces(const Ray& r) const {
    TraceContext context;
    init_context(context);
    RTCRay ray = embree_ray(r);
    occluded1(impl_->surfaces, context, ray);
    return ray.tfar == -std::numeric_limits<float>::infinity();
}

}  // namespace splatray
