// Volume method (RayGaussX-style): the Gaussians as one density field, sigma(x) = sum_l sigma_l G_l(x), whose
// radiance is the density-weighted mix of their colours, integrated by emission-absorption along the ray.
//
// The ray is marched in slabs. One overlap traversal gathers every Gaussian whose bound crosses the slab; the
// slab's samples then evaluate only those. Each step holds the density and colour of its midpoint, so its
// opacity is exact for that piece: 1 - exp(-sigma dt), and its radiance weight T dt (1 - e^-x) / x, x = sigma dt.
// Empty space is skipped: a slab that gathers nothing is followed by a closest-entry traversal that jumps to the
// next Gaussian (or ends the ray), and inside a slab the march starts at its first Gaussian and ends after its
// last. The step grows with distance and as the transmittance falls (RayGaussX's adaptive step).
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

// Collects the field of the Gaussians an overlap traversal reports (a slab's), colours included.
class FieldGather final : public HitCollector {
public:
    FieldGather(const Scene& scene, const Ray& ray, const RenderSettings& settings, std::vector<FieldGaussian>& field)
        : scene_(scene), ray_(ray), settings_(settings), shading_(scene, ray, settings), field_(field),
          log_density_scale_(std::log(settings.density_scale)) {}

    float add(const GaussianHit& hit, float tfar) override {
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
                                       shading_.color(hit.instance, hit.index), hit.instance, hit.index});
        return tfar;
    }

private:
    const Scene& scene_;
    const Ray& ray_;
    const RenderSettings& settings_;
    GaussianShading shading_;
    std::vector<FieldGaussian>& field_;
    ObjectRay object_;
    float log_density_scale_;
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
class Marcher {
public:
    Marcher(const Scene& scene, const RenderSettings& settings, std::vector<FieldGaussian>& field)
        : scene_(scene), settings_(settings), field_(field),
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
        while (t < t_end) {
            // Gather the slab's Gaussians (and the surface, if there is one inside the slab).
            const double slab_length = settings_.volume_slab_steps * step(t, transmittance, length_);
            const float slab_begin = float(t);
            const float slab_end = float(std::min(double(t_end), std::max(t + slab_length, double(std::nextafter(slab_begin, t_end)))));
            field_.clear();
            FieldGather gather(scene_, ray, settings_, field_);
            const SurfaceHit surface = trace(ray, slab_begin, slab_end, gather);
            if (field_.empty() && skip) {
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
                continue;
            }
            double march_end = surface.valid() ? surface.t : slab_end;
            if (skip && !field_.empty()) {
                double first = field_[0].enter, last = field_[0].exit;
                for (const FieldGaussian& g : field_) {
                    first = std::min(first, g.enter);
                    last = std::max(last, g.exit);
                }
                t = std::max(t, first);
                march_end = std::min(march_end, last);
            }
            for (FieldGaussian& g : field_) g.cdf = g.erf_at(t);
            if (observer) observer->begin_slab(field_);
            bool saturated = false;
            while (t < march_end && !saturated) {
                double t_next = std::min(march_end, t + step(t, transmittance, length_));
                if (!(t_next > t)) t_next = std::nextafter(t, std::numeric_limits<double>::infinity());
                // The step's optical depth x = sum of the Gaussians' exact integrals over it, and their
                // integral-weighted colour.
                MarchStep s{t, t_next, 0, transmittance, 0, Vec3(), Vec3()};
                for (FieldGaussian& g : field_) {
                    g.depth = 0;
                    if (t_next <= g.enter || t >= g.exit) continue;  // its cdf stays exact: clamped there
                    const double cdf = g.erf_at(t_next);
                    g.depth = g.half_mass * (cdf - g.cdf);
                    g.cdf = cdf;
                    s.optical_depth += g.depth;
                    if (emission) s.colored += g.color * float(g.depth);
                }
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
                    observer->step(field_, s);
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

    void finish(GaussianSegment& segment, double transmittance, uint32_t samples) {
        segment.transmittance = float(transmittance);
        segment.composited = samples;
        segment.traversals = traversals_;
        traversals_ = 0;
    }

    const Scene& scene_;
    const RenderSettings& settings_;
    std::vector<FieldGaussian>& field_;
    GaussianResponse response_;
    uint32_t traversals_ = 0;
};

}  // namespace

GaussianSegment march_volume(const Scene& scene, const Ray& ray, const RenderSettings& settings,
                             MarchObserver* observer) {
    std::vector<FieldGaussian> field;
    return Marcher(scene, settings, field).march(ray, true, observer);
}

void trace_volume(const Scene& scene, const Ray* rays, int count, const RenderSettings& settings,
                  GaussianSegment* segments) {
    std::vector<FieldGaussian> field;
    Marcher marcher(scene, settings, field);
    for (int i = 0; i < count; ++i) segments[i] = marcher.march(rays[i], true);
}

float volume_transmittance(const Scene& scene, const Ray& ray, const RenderSettings& settings, SurfaceHit& surface) {
    std::vector<FieldGaussian> field;
    const GaussianSegment segment = Marcher(scene, settings, field).march(ray, false);
    surface = segment.surface;
    return segment.transmittance < settings.transmittance_min ? 0.0f : segment.transmittance;
}

}  // namespace splatray
