// Volume method (RayGaussX-style): the Gaussians as one density field, sigma(x) = sum_l sigma_l G_l(x), whose
// radiance is the density-weighted mix of their colours, integrated by emission-absorption along the ray.
//
// The ray is gathered in slabs. An overlap traversal gathers the Gaussians whose bound crosses the slab and that
// earlier slabs did not gather (each Gaussian is gathered once per ray and kept until the march passes its exit);
// a step then evaluates only the Gaussians it may cross. Within a step each Gaussian's optical depth is exact (an
// erf difference), composited as emission-absorption with constant properties. A packet's first slabs are
// gathered together and reach where the previous packet of the tile ended (its Horizon); later slabs double in
// length while they find Gaussians. Where the slabs lie changes the speed, never the steps. Empty space is
// skipped: the march jumps over the gaps between the Gaussians' bounds, and where nothing gathered lies ahead
// after a slab that found nothing, a closest-entry traversal jumps to the next Gaussian (or ends the ray). The
// step grows with distance and as the transmittance falls (RayGaussX's adaptive step).
// The backward pass (train/backward_volume.cpp) replays this very march through march_volume (render/volume.h).
#include <algorithm>
#include <cmath>
#include <limits>
#include <optional>
#include <vector>

#include "math/simd.h"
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

    float add(GaussianHit hit, float tfar) override {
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
    GaussianColor shade(const FieldGaussian& g) { return shading_.shade(g.instance, g.index); }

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
    float add(GaussianHit hit, float tfar) override {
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
// The steps depend on the ray, the field and the transmittance alone, never on how the Gaussians were gathered:
// a step is evaluated once the gather covers it, with every Gaussian whose bound it may cross. So the gather's
// slabs (and the horizon's guess of where the ray ends) change the speed, never the image, and a replay with
// other slabs (the backward's) marches the very same steps.
//
// Each Gaussian is gathered once per ray: a slab's traversal starts where the previous one ended and skips the
// Gaussians that one reported (GaussianQuery::overlap tells them). The gathered Gaussians wait, sorted by where
// the ray enters them, until a step reaches them, and leave the field once the march has passed their exit.
class Marcher {
public:
    // A gathered Gaussian not entered yet: where the ray enters it, and ties broken by ids, so that the field's
    // order (and with it every sum) is the same however the slabs fell.
    struct Waiting {
        double enter;
        uint32_t instance, index;
        uint32_t gathered;  // its place in Buffers::gathered
        struct Before {
            bool operator()(const Waiting& a, const Waiting& b) const {
                if (a.enter != b.enter) return a.enter < b.enter;
                return a.instance != b.instance ? a.instance < b.instance : a.index < b.index;
            }
        };
    };

    // The field's buffers, kept between rays.
    struct Buffers {
        std::vector<FieldGaussian> field;     // entered, not yet passed, in the order they were entered
        std::vector<FieldGaussian> gathered;  // everything the ray's slabs gathered, as they came
        std::vector<Waiting> waiting;         // those not entered yet, sorted by entry
        std::vector<double> cdfs;             // a step's erfs, one per Gaussian of the field
    };

    Marcher(const Scene& scene, const RenderSettings& settings, Buffers& buffers)
        : scene_(scene), settings_(settings), field_(buffers.field), gathered_(buffers.gathered),
          waiting_(buffers.waiting), cdfs_(buffers.cdfs), response_(settings.alpha_min, settings.alpha_max) {}

    // Sets up the march of `ray` (kept by reference until run() returns); false if it misses the scene.
    // `observer` (the backward replay) is told every step; it needs emission. The first slab reaches `guess`.
    bool begin(const Ray& ray, bool emission, MarchObserver* observer, float guess) {
        float t_begin = ray.tnear, t_end = ray.tfar;
        if (!clip_to_box(ray, scene_.bvh().bounds(), t_begin, t_end)) return false;
        ray_ = &ray;
        emission_ = emission;
        observer_ = observer;
        length_ = length(ray.direction);
        t_begin_ = t_begin;
        end_ = t_end;
        surface_ = SurfaceHit{};
        field_.clear();
        gathered_.clear();
        waiting_.clear();
        next_waiting_ = 0;
        gathered_to_ = t_begin;
        contiguous_ = false;
        growth_ = 1;
        guess_ = guess;
        traversals_ = 0;
        gather_.emplace(scene_, ray, settings_, gathered_);
        return true;
    }

    // The next slab, for the caller to trace with collector() (several rays' first slabs go in one packet) and
    // hand to close_slab: [where the last one ended, a slab's length on, at least to the guess].
    Ray open_slab(double transmittance) {
        const float slab_begin = gathered_to_;
        const double slab_length = growth_ * settings_.volume_slab_steps * step(slab_begin, transmittance);
        if (settings_.volume_skip_empty) growth_ = std::min(2 * growth_, kMaxSlabGrowth);
        const double reach = std::max({slab_begin + slab_length, double(guess_),
                                       double(std::nextafter(slab_begin, end_))});
        guess_ = -std::numeric_limits<float>::infinity();  // the first slab only
        // The Gaussians entered so far leave the queue, so that it holds what is still ahead.
        waiting_.erase(waiting_.begin(), waiting_.begin() + std::ptrdiff_t(next_waiting_));
        next_waiting_ = 0;
        gathered_before_ = gathered_.size();
        gather_->start(slab_begin, contiguous_);
        Ray slab = *ray_;
        slab.tnear = slab_begin;
        slab.tfar = float(std::min(double(end_), reach));
        return slab;
    }
    FieldGather& collector() { return *gather_; }

    // Takes in what the slab's traversal gathered, and the surface it found inside the slab (if any), where the
    // march then ends.
    void close_slab(const Ray& slab, const SurfaceHit& surface) {
        ++traversals_;
        contiguous_ = true;
        gathered_to_ = slab.tfar;
        gathered_any_ = gathered_.size() > gathered_before_;
        // Sorted as small keys (the Gaussians themselves stay where they were gathered).
        const size_t waited = waiting_.size();
        for (size_t i = gathered_before_; i < gathered_.size(); ++i) {
            const FieldGaussian& g = gathered_[i];
            waiting_.push_back(Waiting{g.enter, g.instance, g.index, uint32_t(i)});
        }
        const auto middle = waiting_.begin() + std::ptrdiff_t(waited);
        std::sort(middle, waiting_.end(), Waiting::Before());
        std::inplace_merge(waiting_.begin(), middle, waiting_.end(), Waiting::Before());
        if (surface.valid()) {
            surface_ = surface;
            end_ = surface.t;
        }
    }

    // Marches the ray begun, gathering the slabs it still needs one by one.
    GaussianSegment run() {
        GaussianSegment segment;
        const bool skip = settings_.volume_skip_empty;
        double t = t_begin_, transmittance = 1;
        uint32_t samples = 0;
        bool saturated = false;
        while (!saturated) {
            // Over a gap in the field, jump to the next Gaussian (or end at the surface or the scene's edge).
            if (skip && field_.empty() && !next_entry(t, transmittance)) break;
            if (!(t < end_)) break;
            double t_next = std::min(t + step(t, transmittance), double(end_));
            if (!(t_next > t)) t_next = std::nextafter(t, std::numeric_limits<double>::infinity());
            while (gathered_to_ < t_next && gathered_to_ < end_ && !surface_.valid()) gather_slab(transmittance);
            t_next = std::min(t_next, double(end_));  // a surface the gather found
            // The Gaussians the step enters join the field.
            while (next_waiting_ < waiting_.size() && waiting_[next_waiting_].enter < t_next) {
                FieldGaussian& g = gathered_[waiting_[next_waiting_++].gathered];
                if (!(g.exit > t)) continue;
                g.cdf = g.erf_at(t);
                if (emission_) {
                    g.shaded = gather_->shade(g);
                    g.color = g.shaded.lit();
                }
                if (observer_) observer_->entered(g);
                field_.push_back(g);
            }
            // The step's optical depth x = sum of the Gaussians' exact integrals over it, and their
            // integral-weighted colour; the Gaussians it has passed leave the field. The erfs at its end
            // first, all at once (vectorised).
            cdfs_.resize(field_.size());
            for (size_t i = 0; i < field_.size(); ++i)
                cdfs_[i] = field_[i].rate * (field_[i].clamp(t_next) - field_[i].peak);
            erf_each(cdfs_.data(), cdfs_.size());
            MarchStep s{t, t_next, 0, transmittance, 0, Vec3(), Vec3(), {}};
            size_t kept = 0;
            for (size_t i = 0; i < field_.size(); ++i) {
                FieldGaussian& g = field_[i];
                if (t >= g.exit) continue;
                const double cdf = cdfs_[i];
                g.depth = g.half_mass * (cdf - g.cdf);
                g.cdf = cdf;
                s.optical_depth += g.depth;
                if (emission_) {
                    s.colored += g.color * float(g.depth);
                    s.split.add(g.shaded, float(g.depth));
                }
                if (kept != i) field_[kept] = g;
                ++kept;
            }
            field_.resize(kept);
            ++samples;
            const double step_start = t, mid = 0.5 * (t + t_next), x = s.optical_depth;
            t = t_next;
            if (!(x > 0)) continue;
            const double absorbed = -std::expm1(-x);
            if (emission_) {
                // T (1 - e^-x) / x per unit of optical depth, which tends to T as the step empties.
                s.radiance_weight = transmittance * (x > 1e-12 ? absorbed / x : 1.0 - 0.5 * x);
                segment.radiance += s.colored * float(s.radiance_weight);
                segment.light.add_scaled(s.split, float(s.radiance_weight));
                segment.depth_sum += float(transmittance * absorbed * mid);
            }
            // Within a step the density is taken as even: T falls as e^(-x s) over its fraction s.
            if (transmittance >= 0.5 && transmittance * (1 - absorbed) < 0.5)
                segment.median_t = float(step_start + (t_next - step_start) * std::log(2 * transmittance) / x);
            transmittance *= 1 - absorbed;
            if (observer_) {
                s.radiance = segment.radiance;
                observer_->step(field_.data(), field_.size(), s);
            }
            saturated = transmittance < settings_.transmittance_min;  // nothing behind is visible
        }
        if (!saturated) segment.surface = surface_;
        ended_at_ = saturated ? float(t) : surface_.valid() ? surface_.t : std::numeric_limits<float>::infinity();
        segment.transmittance = float(transmittance);
        segment.composited = samples;
        segment.traversals = traversals_;
        return segment;
    }

    // Where the last run ended: saturated, at its surface, or (infinity) out of the scene.
    float ended_at() const { return ended_at_; }

private:
    // Step along the ray parameter at t.
    double step(double t, double transmittance) const {
        double metres = settings_.volume_step_min;
        if (settings_.volume_adaptive_step) {
            const double growth = transmittance > 0 ? 1.0 / std::cbrt(transmittance) : HUGE_VAL;
            metres = std::min(std::max(t * length_ / settings_.volume_beta, metres) * growth,
                              double(settings_.volume_step_max));
        }
        return metres / length_;
    }

    void gather_slab(double transmittance) {
        const Ray slab = open_slab(transmittance);
        close_slab(slab, trace(slab, *gather_));
    }

    // With the field empty: moves t on to where the next Gaussian is entered (if after t), gathering further as
    // needed; false if none is before the ray's end. After a slab that gathered nothing, a closest-entry
    // traversal finds it (or a surface in front of it) in one go, and the gather starts again from there.
    bool next_entry(double& t, double transmittance) {
        while (next_waiting_ == waiting_.size()) {
            if (surface_.valid() || !(gathered_to_ < end_)) return false;
            if (contiguous_ && !gathered_any_) {
                NearestEntry next;
                Ray rest = *ray_;
                rest.tnear = gathered_to_;
                rest.tfar = end_;
                ++traversals_;
                const SurfaceHit beyond = trace(rest, next);
                if (beyond.valid()) {  // nearer than every Gaussian ahead
                    surface_ = beyond;
                    end_ = beyond.t;
                    return false;
                }
                if (!next.found()) return false;
                // t moves on below, to the entry the next slab gathers (next.t is that entry rounded to float).
                gathered_.clear();
                waiting_.clear();
                next_waiting_ = 0;
                gathered_to_ = next.t;
                contiguous_ = false;  // the next slab's traversal reports every Gaussian it crosses
                growth_ = 1;
            }
            gather_slab(transmittance);
        }
        t = std::max(t, waiting_[next_waiting_].enter);
        return true;
    }

    SurfaceHit trace(const Ray& part, HitCollector& collector) const {
        const GaussianHit unused = GaussianHit::all_up_to(part.tnear);
        return scene_.bvh().intersect(part, unused, response_, collector, GaussianQuery::overlap);
    }

    const Scene& scene_;
    const RenderSettings& settings_;
    std::vector<FieldGaussian>& field_;
    std::vector<FieldGaussian>& gathered_;
    std::vector<Waiting>& waiting_;
    std::vector<double>& cdfs_;
    GaussianResponse response_;
    // The ray being marched.
    const Ray* ray_ = nullptr;
    bool emission_ = true;
    MarchObserver* observer_ = nullptr;
    std::optional<FieldGather> gather_;
    float length_ = 1;             // |direction|
    float t_begin_ = 0;            // where the ray enters the scene's box
    float end_ = 0;                // where the march ends: the scene's edge, or the first surface once gathered
    SurfaceHit surface_;           // that surface
    size_t next_waiting_ = 0;      // waiting_[next_waiting_...] have not been entered yet
    float gathered_to_ = 0;        // where the last slab ended: every Gaussian crossing the ray before it is known
    size_t gathered_before_ = 0;   // gathered_.size() when the open slab was opened
    bool contiguous_ = false;      // whether the next slab starts where the last one ended
    bool gathered_any_ = false;    // whether the last slab found Gaussians
    double growth_ = 1;            // the next slab's length in units of volume_slab_steps steps
    float guess_ = 0;              // the horizon: the first slab reaches at least this far
    uint32_t traversals_ = 0;
    float ended_at_ = 0;
};

}  // namespace

void march_volume(const Scene& scene, const Ray* rays, int count, const RenderSettings& settings,
                  MarchObserver* const* observers, GaussianSegment* segments, Horizon* horizon, bool emission) {
    // One set of buffers per lane and thread, kept between packets: no allocation per ray.
    thread_local Marcher::Buffers buffers[kPacketSize];
    std::optional<Marcher> marchers[kPacketSize];
    // Without skipping, every slab spans volume_slab_steps steps (the plain march, the ablations' baseline).
    const float guess = horizon && settings.volume_skip_empty ? horizon->t : -std::numeric_limits<float>::infinity();
    Ray slabs[kPacketSize];
    GaussianHit unused[kPacketSize];
    HitCollector* collectors[kPacketSize];
    int lanes[kPacketSize], n = 0;
    for (int i = 0; i < count; ++i) {
        segments[i] = GaussianSegment{};
        Marcher& marcher = marchers[i].emplace(scene, settings, buffers[i]);
        if (!marcher.begin(rays[i], emission, observers ? observers[i] : nullptr, guess)) continue;
        slabs[n] = marcher.open_slab(1.0);
        unused[n] = GaussianHit::all_up_to(slabs[n].tnear);
        collectors[n] = &marcher.collector();
        lanes[n++] = i;
    }
    if (n == 0) return;
    // The first slabs in one packet traversal: neighbouring rays share the BVH walk and each Gaussian's read.
    SurfaceHit surfaces[kPacketSize];
    const GaussianResponse response(settings.alpha_min, settings.alpha_max);
    scene.bvh().intersect(n, slabs, unused, response, collectors, surfaces, GaussianQuery::overlap);
    float packet_end = 0;
    for (int j = 0; j < n; ++j) {
        Marcher& marcher = *marchers[lanes[j]];
        marcher.close_slab(slabs[j], surfaces[j]);
        segments[lanes[j]] = marcher.run();
        packet_end = std::max(packet_end, marcher.ended_at());
    }
    if (horizon) horizon->t = packet_end * Horizon::kMargin;
}

void trace_volume(const Scene& scene, const Ray* rays, int count, const RenderSettings& settings,
                  GaussianSegment* segments, Horizon* horizon) {
    march_volume(scene, rays, count, settings, nullptr, segments, horizon);
}

float volume_transmittance(const Scene& scene, const Ray& ray, const RenderSettings& settings, SurfaceHit& surface) {
    GaussianSegment segment;
    march_volume(scene, &ray, 1, settings, nullptr, &segment, nullptr, false);
    surface = segment.surface;
    return segment.transmittance < settings.transmittance_min ? 0.0f : segment.transmittance;
}

}  // namespace splatray
