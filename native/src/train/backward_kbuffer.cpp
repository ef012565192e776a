// Backward pass of the kbuffer render. Each ray's traversal is replayed (the very code the render runs,
// traverse_kbuffer, so the hits, their order and where the ray stops are the same) and its hits are
// differentiated front to back from the final colour and transmittance (as 3DGRT does).
#include <algorithm>
#include <cmath>
#include <optional>

#include "render/methods.h"
#include "scene/gaussians.h"
#include "train/backward.h"
#include "train/gradients.h"

namespace splatray {
namespace {

// Adds dL/d(parameters) of one Gaussian for dL/dalpha at its peak on a ray, alpha = min(alpha_max, o exp(−D²/2)):
// the opacity's into its slot, the geometry's as a point of dL/dD² into `moments` (the tile's sums for it). The
// clamp has a zero gradient. By the envelope theorem the peak t* is held fixed: it minimises D² along the ray, so
// dD²/dt* is zero there.
void accumulate_alpha_gradient(const ActivatedGaussian& g, const Vec3d& offset, double d_alpha, float alpha_max,
                               float* slot, DistanceMoments& moments) {
    const Vec3d whitened = g.whiten(offset);
    const double alpha = g.opacity * std::exp(-0.5 * dot(whitened, whitened));
    if (!(alpha < alpha_max)) return;
    slot[GradientSlot::opacity] += float(d_alpha * alpha * (1 - g.opacity));  // sigmoid'
    moments.add_point(-0.5 * alpha * d_alpha, offset);  // dL/dD²
}

// A Gaussian's profile along a ray, in double from the trained parameters: D²(t) = D²(t*) + dd (t − t*)², with
// the peak t* = −(o'·d') / (d'·d') and dd = d'·d'.
struct Profile {
    double peak, dd;
};

Profile profile(const ActivatedGaussian& g, Vec3 origin, Vec3 direction) {
    const Vec3d o = g.whiten(g.offset(origin, direction, 0)), d = g.whiten(make_vec3d(direction));
    const double dd = dot(d, d);
    return {-dot(o, d) / dd, dd};
}

// Adds dL/d(parameters) for dL/dalpha' of a hit the ray starts inside: alpha' = 1 − (1 − a)^f, a the peak alpha
// and f = Φ(u) the share of the profile beyond the start, u = (t* − start)·sqrt(dd) (docs/rendering_model.md).
// u is a function of the coefficients of D²(t* + τ) = c0 + c1 τ + c2 τ² (c1 = 0 at the peak, c2 = dd), and those
// of D² at the three points t* − h, t*, t* + h; so its gradient reaches the parameters as three points' dL/dD²,
// as a peak's does. h = 1/sqrt(dd), a standard deviation, keeps the three points apart in whitened space.
void accumulate_inside_gradient(const ActivatedGaussian& g, const ObjectFrame& frame, const Profile& profile,
                                double ahead, double d_alpha, float alpha_max, float* slot,
                                DistanceMoments& moments) {
    const double root_dd = std::sqrt(profile.dd), u = ahead * root_dd;
    const double share = 0.5 * std::erfc(-u * 0.70710678118654752);
    const Vec3d at_peak = g.offset(frame.origin, frame.direction, profile.peak);
    const Vec3d whitened = g.whiten(at_peak);
    const double a = std::min(double(alpha_max), g.opacity * std::exp(-0.5 * dot(whitened, whitened)));
    const double survival = std::pow(1 - a, share);  // (1 − a)^f
    accumulate_alpha_gradient(g, at_peak, d_alpha * share * survival / (1 - a), alpha_max, slot, moments);

    const double d_u = -d_alpha * survival * std::log1p(-a) * std::exp(-0.5 * u * u) * 0.39894228040143268;
    // u = (t0 − start)·sqrt(c2) − c1 / (2 sqrt(c2)) about t0 = t*, where c1 = 0.
    const double d_c1 = -d_u / (2 * root_dd), d_c2 = d_u * ahead / (2 * root_dd);
    const double h = 1 / root_dd;  // c1 = (D²₊ − D²₋) / 2h, c2 = (D²₊ + D²₋ − 2 D²₀) / 2h²
    moments.add_point(d_c1 / (2 * h) + d_c2 / (2 * h * h), g.offset(frame.origin, frame.direction, profile.peak + h));
    moments.add_point(-d_c1 / (2 * h) + d_c2 / (2 * h * h), g.offset(frame.origin, frame.direction, profile.peak - h));
    moments.add_point(-d_c2 / (h * h), at_peak);
}

// Replays one ray's compositing and differentiates each hit from the final colour and transmittance:
// with C_≤i the colour after hit i, dC/dalpha_i = T_i c_i − (C − C_≤i) / (1 − alpha_i) and
// dA/dalpha_i = T / (1 − alpha_i).
class BackwardSink final : public HitSink {
public:
    BackwardSink(const Scene& scene, const TrainableCloud& cloud, const Ray& ray, const RenderSettings& settings,
                 const float* rgba, const float* d_rgba, float* gradients, TileSums& tile)
        : scene_(scene), cloud_(cloud), ray_(ray), settings_(settings),
          compositor_(scene, ray, settings, Compositor::Radiance::split_and_stored), rgba_(rgba), d_rgba_(d_rgba),
          gradients_(gradients), tile_(tile), sh_count_((cloud.sh_degree + 1) * (cloud.sh_degree + 1)),
          stride_(GradientSlot::stride(sh_count_)) {}

    bool composite(const GaussianHit& hit) override {
        const float transmittance = compositor_.segment.transmittance;
        const bool more = compositor_.add(hit);
        differentiate(hit, transmittance);
        return more;
    }
    float transmittance() const override { return compositor_.segment.transmittance; }

private:
    void differentiate(const GaussianHit& hit, float transmittance) {
        frame_.enter(scene_, ray_, hit.instance, cloud_.sh_degree);
        float* slot = gradients_ + size_t(hit.index) * size_t(stride_);
        const double weight = double(transmittance) * hit.alpha;
        slot[GradientSlot::weight] += float(weight);

        // The colour exactly as the compositor computed it (before its clamp at 0), and its SH gradient.
        const float* coefficients = cloud_.sh + size_t(hit.index) * 3 * size_t(sh_count_);
        Vec3 color(0.5f, 0.5f, 0.5f);
        for (int k = 0; k < sh_count_; ++k) color += Vec3(coefficients + 3 * k) * frame_.basis[k];
        const double d_color[3] = {d_rgba_[0] * weight, d_rgba_[1] * weight, d_rgba_[2] * weight};
        accumulate_color_gradient(frame_.basis, sh_count_, color, d_color, slot);

        const Vec3 accumulated = compositor_.segment.radiance;  // C_≤i
        const double inv_survival = 1.0 / (1.0 - double(hit.alpha));
        double d_alpha = d_rgba_[3] * (1.0 - double(rgba_[3])) * inv_survival;
        for (int c = 0; c < 3; ++c) {
            if (color[c] > 0) d_alpha += d_rgba_[c] * transmittance * color[c];  // clamped: it adds nothing to C
            d_alpha -= d_rgba_[c] * (double(rgba_[c]) - double(accumulated[c])) * inv_survival;
        }
        TileSums::Sums& sums = tile_.sums(hit.index);
        const ActivatedGaussian& gaussian = sums.gaussian;
        DistanceMoments& moments = sums.moments;
        const Profile along = profile(gaussian, frame_.origin, frame_.direction);
        const double ahead = along.peak - double(ray_.start);
        if (ahead > 0 && ahead * ahead * along.dd >= kWhollyAheadSigmas * kWhollyAheadSigmas)
            accumulate_alpha_gradient(gaussian, gaussian.offset(frame_.origin, frame_.direction, along.peak), d_alpha,
                                      settings_.alpha_max, slot, moments);
        else
            accumulate_inside_gradient(gaussian, frame_, along, ahead, d_alpha, settings_.alpha_max, slot, moments);
    }

    const Scene& scene_;
    const TrainableCloud& cloud_;
    const Ray& ray_;
    const RenderSettings& settings_;
    Compositor compositor_;
    const float* rgba_;
    const float* d_rgba_;
    float* gradients_;
    TileSums& tile_;
    int sh_count_, stride_;
    ObjectFrame frame_;
};

// Differentiates one tile's rays, kPacketSize at a time (traced together, as the render traces them).
void backward_tile(const Scene& scene, const TrainableCloud& cloud, const CameraDesc& camera,
                   const RenderSettings& settings, PixelGradients pixels, int x0, int x1, int y0, int y1,
                   float* gradients) {
    TileSums tile(cloud);
    Horizon horizon;
    for_each_ray_packet(camera, pixels, x0, x1, y0, y1, [&](const Ray* rays, const size_t* indices, int count) {
        std::optional<BackwardSink> sinks[kPacketSize];
        HitSink* sink_pointers[kPacketSize];
        for (int i = 0; i < count; ++i) {
            const size_t pixel = indices[i];
            sinks[i].emplace(scene, cloud, rays[i], settings, pixels.rgba + 4 * pixel, pixels.d_rgba + 4 * pixel,
                             gradients, tile);
            sink_pointers[i] = &*sinks[i];
        }
        SurfaceHit surfaces[kPacketSize];
        uint32_t traversals[kPacketSize];
        traverse_kbuffer(scene, rays, count, settings, sink_pointers, surfaces, traversals, &horizon);
    });
    const int stride = GradientSlot::stride((cloud.sh_degree + 1) * (cloud.sh_degree + 1));
    tile.drain([&](const TileSums::Sums& sums) {
        accumulate_distance_gradient(sums.gaussian, sums.moments, gradients + size_t(sums.index) * size_t(stride));
    });
}

}  // namespace

void backward_kbuffer(const Scene& scene, const TrainableCloud& cloud, const CameraDesc& camera,
                      const RenderSettings& settings, PixelGradients pixels, CloudGradients out) {
    backward_tiles(cloud, camera, settings, [&](int x0, int x1, int y0, int y1, float* gradients) {
        backward_tile(scene, cloud, camera, settings, pixels, x0, x1, y0, y1, gradients);
    }, out);
}

}  // namespace splatray
