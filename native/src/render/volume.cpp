// Volume method (RayGaussX-style): the Gaussians as one density field, sigma(x) = sum_l sigma_l G_l(x), whose
// radiance is the density-weighted mix of their colours, integrated by emission-absorption along the ray.
//
// The ray is marched in slabs. An overlap traversal gathers the Gaussians whose bound crosses the slab and that
// earlier slabs did not gather (each Gaussian is gathered once per ray and kept until the march passes its exit);
// a step then evaluates only the Gaussians it may cross. Within a step each Gaussian's optical depth is exact (an
// erf difference), composited as emission-absorption with constant properties. Slabs double in length while they
// find Gaussians. Empty space is skipped: a slab that gathers nothing is followed by a closest-entry traversal
// that jumps to the next Gaussian (or ends the ray), and inside a slab the march jumps over the gaps between its
// Gaussians' bounds. The step grows with distance and as the transmittance falls (RayGaussX's adaptive step).
// The backward pass (train/backward_volume.cpp) replays this very march through march_volume (render/volume.h).
#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "render/methods.h"
#include "render/volume.h"

namespace splatray {
namespace {

constexpr double kSqrtPi = 1.7724538509055160273;
// Slabs double in length, up to this many times volume_slab_steps steps, while the march finds Gaussians in
// them (a Gaussian is gathered once per ray, but every traversal tests the ones it carries again).
constexpr double kMaxSlabGrowth = 16;

// Where the ray meets an instance's cloud, in its object space (t is the same parameter in both spaces).
struct ObjectRay {
    uint32_t instance = kInvalidId;
    const GaussianSet* cloud = nullptr;
    Vec3 origin, direction;
    float log_length = 0;  // ln |direction|: densities are per unit of object-space length

    void enter(const Scene& scene, const Ray& ray, uint32_t id) {
        if (id == instance) return;
        const Instance& object = scene.instance(id);
        instance = id;
        cloud = &scene.cloud(object.prototype);
        origin = object.world_to_object.point(ray.origin);
        direction = object.world_to_object.vector(ray.direction);
        log_length = std::log(length(direction));
    }
};

// Collects the field of the Gaussians an overlap traversal reports (a slab's); their colours on demand.
class FieldGather final : public HitCollector {
public:
    FieldGather(const Scene& scene, const Ray& ray, const RenderSettings& settings, std::vector<FieldGaussian>& field)
        : scene_(scene), ray_(ray), settings_(settings), shading_(scene, ray, settings), field_(field),
          log_density_scale_(std::log(settings.density_scale)) {}

    // The next traversal starts at `tnear`; if `known`, where the previous one ended: the Gaussians it reports
    // entered before tnear (reported at tnear) were reported by that one, and are not gathered again.
    void start(float tnear, bool known) {
        known_before_ = known ? tnear : -std::numeric_limits<float>::infinity();
    }

    float add(const GaussianHit& hit, float tfar) override {
        if (hit.t <= known_before_) return tfar;
        object_.enter(scene_, ray_, hit.instance);
        const Particle& p = object_.cloud->particle(hit.index);
        const Vec3 o = object_.origin, d = object_.direction;
        const RayProfile profile = ray_profile(p, o.x, o.y, o.z, d.x, d.y, d.z);
        const double slack =
            double(bound_radius_squared(p.opacity, settings_.alpha_min, settings_.bound_scale)) - profile.d2;
        if (!(slack > 0) || !(profile.dd > 0)) return tfar;
        const double half = std::sqrt(slack / profile.dd);
        const double log_density = p.log_density + log_density_scale_ + object_.log_length - 0.5 * profile.d2;
        const double rate = std::sqrt(0.5 * profile.dd), density = std::exp(log_density);
        field_.push_back(FieldGaussian{profile.peak, rate, density, density * (0.5 * kSqrtPi) / rate,
                                       profile.peak - half, profile.peak + half, 0, 0,
                                       Vec3(), hit.instance, hit.index, 0});
        return tfar;
    }

    // A gathered Gaussian's colour along the ray (asked once the march enters it).
    Vec3 color(const FieldGaussian& g) { return shading_.color(g.instance, g.index); }

private:
    const Scene& scene_;
    const Ray& ray_;
    const RenderSettings& settings_;
    GaussianShading shading_;
    std::vector<FieldGaussian>& field_;
    ObjectRay object_;
    float log_density_scale_;
    float known_before_ = -std::numeric_limits<float>::infinity();
};

// The closest-entry query: pulls the far end in to the nearest bound entered.
class NearestEntry final : public HitCollector {
public:
    float add(const GaussianHit& hit, float tfar) override {
        t = std::min(t, hit.t);
        return std::min(tfar, t);
    }
    float t = std::numeric_limits<float>::infinity();
    bool found() const { return t < std::numeric_limits<float>::infinity(); }
};

// The ray's parameter interval inside the box (padded, so that a surface on the box's face stays inside), or false.
bool clip_to_box(const Ray& ray, const Box& box, float& t0, float& t1) {
    const Vec3 size = box.upper - box.lower;
    if (!(size.x >= 0 && size.y >= 0 && size.z >= 0)) return false;
    const float pad = 1e-4f * std::max({size.x, size.y, size.z, 1.0f});
    for (int a = 0; a < 3; ++a) {
        const float inv = 1.0f / ray.direction[a];
        float near = (box.lower[a] - pad - ray.origin[a]) * inv, far = (box.upper[a] + pad - ray.origin[a]) * inv;
        if (near > far) std::swap(near, far);
        // A direction component of zero gives +-inf or NaN: NaN (origin on the slab's face) leaves the bound as is.
        if (near > t0) t0 = near;
        if (far < t1) t1 = far;
    }
    return t0 < t1;
}

// Marches one ray through the field up to its first surface. Without emission only the transmittance is kept
// (shadow rays), and the march stops at the first surface.
//
// Each Gaussian is gathered once per ray: a slab's traversal starts where the previous one ended and skips the
// Gaussians that one reported (GaussianQuery::overlap tells them), which are carried over. The gathered
// Gaussians wait, sorted by where the ray enters them, until a step reaches them, and leave the field once the
// march has passed their exit: a step evaluates only the Gaussians whose bound it may cross.
class Marcher {
public:
    // The field's buffers, kept between rays.
    struct Buffers {
        std::vector<FieldGaussian> field;    // entered, not yet passed, in the order they were entered
        std::vector<FieldGaussian> waiting;  // gathered, not yet entered, sorted by entry
    };

    Marcher(const Scene& scene, const RenderSettings& settings, Buffers& buffers)
        : scene_(scene), settings_(settings), field_(buffers.field), waiting_(buffers.waiting),
          response_(settings.alpha_min, settings.alpha_max) {}

    // `observer` (the backward replay) is told every step; it needs emission.
    GaussianSegment march(const Ray& ray, bool emission, MarchObserver* observer = nullptr) {
        GaussianSegment segment;
        float t_begin = ray.tnear, t_end = ray.tfar;
        if (!clip_to_box(ray, scene_.bvh().bounds(), t_begin, t_end)) return segment;
        const float length_ = length(ray.direction);
        const bool skip = settings_.volume_skip_empty;
        double t = t_begin, transmittance = 1;
        uint32_t samples = 0;
        field_.clear();
        waiting_.clear();
        size_t next_waiting = 0;  // waiting_[next_waiting...] have not been entered yet
        FieldGather gather(scene_, ray, settings_, waiting_);
        float gathered_to = -std::numeric_limits<float>::infinity();  // where the last traversal ended
        double growth = 1;  // the slab's length in units of volume_slab_steps steps
        while (t < t_end) {
            // Gather the slab's Gaussians not met yet (and the surface, if there is one inside the slab).
            const double slab_length = growth * settings_.volume_slab_steps * step(t, transmittance, length_);
            if (skip) growth = std::min(2 * growth, kMaxSlabGrowth);
            const float slab_begin = float(t);
            const float slab_end = float(std::min(double(t_end), std::max(t + slab_length, double(std::nextafter(slab_begin, t_end)))));
            const bool contiguous = slab_begin == gathered_to;
            if (!contiguous) {  // the traversal will report every Gaussian it crosses again
                field_.clear();
                waiting_.clear();
            }
            drop_exited(t);
            waiting_.erase(waiting_.begin(), waiting_.begin() + std::ptrdiff_t(std::min(next_waiting, waiting_.size())));
            next_waiting = 0;
            const size_t waited = waiting_.size();
            gather.start(slab_begin, contiguous);
            const SurfaceHit surface = trace(ray, slab_begin, slab_end, gather);
            gathered_to = slab_end;
            if (waiting_.size() > waited) {
                const auto by_entry = [](const FieldGaussian& a, const FieldGaussian& b) {
                    if (a.enter != b.enter) return a.enter < b.enter;
                    return a.instance != b.instance ? a.instance < b.instance : a.index < b.index;
                };
                std::sort(waiting_.begin() + std::ptrdiff_t(waited), waiting_.end(), by_entry);
                std::inplace_merge(waiting_.begin(), waiting_.begin() + std::ptrdiff_t(waited), waiting_.end(),
                                   by_entry);
            }
            const bool empty = field_.empty() && waiting_.empty();
            if (empty && skip) {
                if (surface.valid()) {
                    segment.surface = surface;
                    break;
                }
                if (slab_end >= t_end) break;
                NearestEntry next;
                const SurfaceHit beyond = trace(ray, slab_end, t_end, next);
                if (beyond.valid()) {  // nearer than every Gaussian ahead
                    segment.surface = beyond;
                    break;
                }
                if (!next.found()) break;
                t = std::max(double(next.t), double(slab_end));
                growth = 1;
                continue;
            }
            double march_end = surface.valid() ? surface.t : slab_end;
            if (skip && !empty) {
                double last = -std::numeric_limits<double>::infinity();
                for (const FieldGaussian& g : field_) last = std::max(last, g.exit);
                for (const FieldGaussian& g : waiting_) last = std::max(last, g.exit);
                march_end = std::min(march_end, last);
            }
            bool saturated = false;
            while (t < march_end && !saturated) {
                if (skip && field_.empty()) {  // a gap before the next Gaussian: jump to it
                    if (next_waiting >= waiting_.size()) break;
                    t = std::max(t, waiting_[next_waiting].enter);
                    if (!(t < march_end)) break;
                }
                double t_next = std::min(march_end, t + step(t, transmittance, length_));
                if (!(t_next > t)) t_next = std::nextafter(t, std::numeric_limits<double>::infinity());
                // The Gaussians the step enters join the field.
                while (next_waiting < waiting_.size() && waiting_[next_waiting].enter < t_next) {
                    FieldGaussian& g = waiting_[next_waiting++];
                    if (!(g.exit > t)) continue;
                    g.cdf = g.erf_at(t);
                    if (emission) g.color = gather.color(g);
                    if (observer) observer->entered(g);
                    field_.push_back(g);
                }
                // The step's optical depth x = sum of the Gaussians' exact integrals over it, and their
                // integral-weighted colour; the Gaussians it has passed leave the field.
                MarchStep s{t, t_next, 0, transmittance, 0, Vec3(), Vec3()};
                size_t kept = 0;
                for (size_t i = 0; i < field_.size(); ++i) {
                    FieldGaussian& g = field_[i];
                    if (t >= g.exit) continue;
                    const double cdf = g.erf_at(t_next);
                    g.depth = g.half_mass * (cdf - g.cdf);
                    g.cdf = cdf;
                    s.optical_depth += g.depth;
                    if (emission) s.colored += g.color * float(g.depth);
                    if (kept != i) field_[kept] = g;
                    ++kept;
                }
                field_.resize(kept);
                ++samples;
                const double mid = 0.5 * (t + t_next), x = s.optical_depth;
                t = t_next;
                if (!(x > 0)) continue;
                const double absorbed = -std::expm1(-x);
                if (emission) {
                    // T (1 - e^-x) / x per unit of optical depth, which tends to T as the step empties.
                    s.radiance_weight = transmittance * (x > 1e-12 ? absorbed / x : 1.0 - 0.5 * x);
                    segment.radiance += s.colored * float(s.radiance_weight);
                    segment.depth_sum += float(transmittance * absorbed * mid);
                }
                transmittance *= 1 - absorbed;
                if (observer) {
                    s.radiance = segment.radiance;
                    observer->step(field_.data(), field_.size(), s);
                }
                saturated = transmittance < settings_.transmittance_min;  // nothing behind is visible
            }
            if (saturated) {
                finish(segment, transmittance, samples);
                return segment;
            }
            if (surface.valid()) {
                segment.surface = surface;
                break;
            }
            t = std::max(t, double(slab_end));
        }
        finish(segment, transmittance, samples);
        return segment;
    }

private:
    // Step along the ray parameter at t, for a ray of direction length `length`.
    double step(double t, double transmittance, float length) const {
        double metres = settings_.volume_step_min;
        if (settings_.volume_adaptive_step) {
            const double growth = transmittance > 0 ? 1.0 / std::cbrt(transmittance) : HUGE_VAL;
            metres = std::min(std::max(t * length / settings_.volume_beta, metres) * growth,
                              double(settings_.volume_step_max));
        }
        return metres / length;
    }

    SurfaceHit trace(const Ray& ray, float tnear, float tfar, HitCollector& collector) {
        Ray part = ray;
        part.tnear = tnear;
        part.tfar = tfar;
        ++traversals_;
        const GaussianHit unused{tnear, 0, kInvalidId, kInvalidId};
        return scene_.bvh().intersect(part, unused, response_, collector, GaussianQuery::overlap);
    }

    // Leaves out the Gaussians the march has passed (their bound ends at or before t).
    void drop_exited(double t) {
        field_.erase(std::remove_if(field_.begin(), field_.end(), [t](const FieldGaussian& g) { return !(g.exit > t); }),
                     field_.end());
    }

    void finish(GaussianSegment& segment, double transmittance, uint32_t samples) {
        segment.transmittance = float(transmittance);
        segment.composited = samples;
        segment.traversals = traversals_;
        traversals_ = 0;
    }

    const Scene& scene_;
    const RenderSettings& settings_;
    std::vector<FieldGaussian>& field_;
    std::vector<FieldGaussian>& waiting_;
    GaussianResponse response_;
    uint32_t traversals_ = 0;
};

}  // namespace

GaussianSegment march_volume(const Scene& scene, const Ray& ray, const RenderSettings& settings,
                             MarchObserver* observer) {
    thread_local Marcher::Buffers buffers;  // the backward replays rays one by one: no allocation per ray
    return Marcher(scene, settings, buffers).march(ray, true, observer);
}

void trace_volume(const Scene& scene, const Ray* rays, int count, const RenderSettings& settings,
                  GaussianSegment* segments) {
    Marcher::Buffers buffers;
    Marcher marcher(scene, settings, buffers);
    for (int i = 0; i < count; ++i) segments[i] = marcher.march(rays[i], true);
}

float volume_transmittance(const Scene& scene, const Ray& ray, const RenderSettings& settings, SurfaceHit& surface) {
    thread_local Marcher::Buffers buffers;  // one shadow ray at a time per thread
    const GaussianSegment segment = Marcher(scene, settings, buffers).march(ray, false);
    surface = segment.surface;
    return segment.transmittance < settings.transmittance_min ? 0.0f : segment.transmittance;
}

}  // namespace splatray
