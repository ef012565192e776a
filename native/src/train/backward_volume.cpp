// Backward pass of the volume render. Each ray's march is replayed (march_volume, the code the render runs: the
// same slabs, steps and gathered Gaussians) and its steps are differentiated front to back from the final colour
// and transmittance, as the kbuffer pass differentiates its hits: no per-ray list of samples is kept.
//
// Step s composites C += T_s f(x_s) E_s, T_{s+1} = T_s e^{−x_s}, with f(x) = (1 − e^{−x}) / x, x_s = Σ_l τ_ls the
// optical depths of the Gaussians over the step and E_s = Σ_l τ_ls c_l. Everything behind step s is scaled by
// e^{−x_s}, so with C_≤s the colour after it (the remaining colour C − C_≤s is known from the forward totals):
//   dC/dτ_ls = T_s f(x_s) c_l + T_s f'(x_s) E_s − (C − C_≤s),   dA/dτ_ls = T (the final transmittance),
//   dC/dc_l = Σ_s T_s f(x_s) τ_ls.
// Held constant, as they are not differentiable or barely matter: where the steps and slabs lie (the adaptive
// step depends on the transmittance, the march's start on the Gaussians' bounds) and where a Gaussian's field is
// cut off at its bound (the density there is alpha_min / opacity of its peak's); where the ray stops.
//
// τ_ls = ∫ σ'_l exp(−D_l²(t)/2) dt over the step (clamped to the bound), σ'_l = density_scale · |d| · σ_l, and
// D²(t) = |S⁻¹Rᵀ(o + t d − μ)|² is quadratic in t. So per Gaussian and ray three sums of dL/dτ against the step
// integrals of exp(−rate² z²) z^n (z = t − peak, n = 0, 1, 2; closed forms in erf and exp) carry everything the
// geometry needs (DistanceMoments: the chain rule the kbuffer pass uses too), and n = 0 alone the density's. They
// add up over the steps through the Gaussian, so the chain rule runs once per Gaussian and ray.
#include <cmath>
#include <vector>

#include "math/simd.h"
#include "render/volume.h"
#include "train/backward.h"
#include "train/gradients.h"

namespace splatray {
namespace {

// f'(x) for f(x) = (1 − e^{−x}) / x, the forward's per-depth radiance weight (by its series near 0, where the
// closed form cancels).
double radiance_weight_slope(double x) {
    if (x < 1e-3) return -0.5 + x * (1.0 / 3 - x * (1.0 / 8));
    return (std::exp(-x) + std::expm1(-x) / x) / x;
}

// What one Gaussian collects along a ray, over its steps: sums of dL/dτ against
// ∫ exp(−rate² z²) z^n, n = 0, 1, 2, and its compositing weight Σ T f τ (the radiance its colour was scaled by).
struct RaySums {
    FieldGaussian gaussian;  // as the march gathered it
    double moment[3] = {0, 0, 0};
    double weight = 0;
    double z_end = NAN, g_end = 0;  // the last step's end, z and exp(−rate² z²): the next step's start
};

// What a tile's rays add up per Gaussian for its geometry and density, and the chain rule from there to the
// parameters, once per Gaussian and tile.
class TileGradients {
public:
    TileGradients(const Scene& scene, const TrainableCloud& cloud, float* gradients)
        : scene(scene), cloud(cloud), gradients(gradients), sh_count((cloud.sh_degree + 1) * (cloud.sh_degree + 1)),
          stride(GradientSlot::stride(sh_count)), sums(cloud) {}

    // The sums are linear in what each ray adds (DistanceMoments in the cloud's object space, and dL/d ln σ).
    void finish() {
        sums.drain([&](const TileSums::Sums& gaussian_sums) {
            float* slot = gradients + size_t(gaussian_sums.index) * size_t(stride);
            // The density σ = density_scale · −ln(1 − min(o, kDensityOpacityMax)) / (sqrt(2π) (s_x s_y s_z)^(1/3)),
            // o = sigmoid(logit): d ln σ / dlogit = o / −ln(1 − o) (−ln(1 − sigmoid) is softplus), zero where the
            // opacity is clamped.
            const ActivatedGaussian& gaussian = gaussian_sums.gaussian;
            const double d_log_density = gaussian_sums.d_log_density;
            if (gaussian.opacity < kDensityOpacityMax)
                slot[GradientSlot::opacity] += float(d_log_density * gaussian.opacity / -std::log1p(-gaussian.opacity));
            for (int k = 0; k < 3; ++k) slot[GradientSlot::log_scale + k] += float(-d_log_density / 3);
            accumulate_distance_gradient(gaussian, gaussian_sums.moments, slot);
        });
    }

    const Scene& scene;
    const TrainableCloud& cloud;
    float* const gradients;
    const int sh_count, stride;
    TileSums sums;
};

// Replays one ray and adds its gradients into the tile's. The colour's chain rule runs once per Gaussian and
// ray, when the ray's march is over (finish).
class RayBackward final : public MarchObserver {
public:
    explicit RayBackward(TileGradients& tile) : tile_(tile) {}

    // Before the ray's march: the ray, its rendered RGBA and dL/dRGBA.
    void start(const Ray& ray, const float* rgba, const float* d_rgba) {
        ray_ = &ray;
        rgba_ = rgba;
        d_rgba_ = d_rgba;
        frame_ = ObjectFrame{};
        sums_.clear();
    }

    void finish() {
        for (const RaySums& sum : sums_)
            if (sum.weight > 0) accumulate(sum);
    }

    // The march meets each Gaussian (each instance of it) once per ray: its sums are tagged on it.
    void entered(FieldGaussian& g) override {
        g.tag = uint32_t(sums_.size());
        sums_.push_back(RaySums{g});
    }

    void step(const FieldGaussian* field, size_t count, const MarchStep& s) override {
        // dL/dτ_ls less its colour's own term: the same for every Gaussian of the step.
        const double slope = s.transmittance * radiance_weight_slope(s.optical_depth);
        double shared = d_rgba_[3] * (1.0 - double(rgba_[3]));
        for (int c = 0; c < 3; ++c)
            shared += d_rgba_[c] * (slope * double(s.colored[c]) - (double(rgba_[c]) - double(s.radiance[c])));
        // exp(−r² z²) at the step's end for every Gaussian at once (vectorised); its start is the last step's end.
        ends_.resize(count);
        for (size_t l = 0; l < count; ++l) {
            const double z = field[l].clamp(s.t1) - field[l].peak;
            ends_[l] = -field[l].rate * field[l].rate * z * z;
        }
        exp_each(ends_.data(), count);
        for (size_t l = 0; l < count; ++l) {
            const FieldGaussian& g = field[l];
            if (!(g.depth > 0)) continue;
            RaySums& sum = sums_[g.tag];
            double d_depth = shared;
            for (int c = 0; c < 3; ++c) d_depth += s.radiance_weight * d_rgba_[c] * double(g.color[c]);
            // ∫ z^n exp(−r² z²) dz over [a, b]: n = 0 from the forward's own erf difference; n = 1 and n = 2
            // (by parts) from the ends.
            const double r2 = g.rate * g.rate;
            const double za = g.clamp(s.t0) - g.peak, zb = g.clamp(s.t1) - g.peak;
            const double ga = za == sum.z_end ? sum.g_end : std::exp(-r2 * za * za), gb = ends_[l];
            sum.z_end = zb;
            sum.g_end = gb;
            const double m0 = g.depth / g.density;
            const double m1 = (ga - gb) / (2 * r2);
            const double m2 = (m0 - (zb * gb - za * ga)) / (2 * r2);
            sum.moment[0] += d_depth * m0;
            sum.moment[1] += d_depth * m1;
            sum.moment[2] += d_depth * m2;
            sum.weight += s.radiance_weight * g.depth;
        }
    }

private:
    void accumulate(const RaySums& sum) {
        const FieldGaussian& g = sum.gaussian;
        frame_.enter(tile_.scene, *ray_, g.instance, tile_.cloud.sh_degree);
        float* slot = tile_.gradients + size_t(g.index) * size_t(tile_.stride);
        slot[GradientSlot::weight] += float(sum.weight);
        const double d_color[3] = {d_rgba_[0] * sum.weight, d_rgba_[1] * sum.weight, d_rgba_[2] * sum.weight};
        accumulate_color_gradient(frame_.basis, tile_.sh_count, g.color, d_color, slot);

        // dL/d ln σ = Σ dL/dτ · τ; the integrand is density · exp(−rate² z²) = σ' exp(−D²(t)/2): dL/dD² at t is
        // −density exp(−rate² z²) dL/dτ / 2, at the offset p(t) = p(peak) + z d from the mean. Both add up over
        // the tile's rays (TileGradients::finish).
        TileSums::Sums& sums = tile_.sums.sums(g.index);
        sums.d_log_density += g.density * sum.moment[0];
        const float* mean = tile_.cloud.means + 3 * size_t(g.index);
        Vec3d base;
        for (int k = 0; k < 3; ++k)
            base[k] = double(frame_.origin[k]) - double(mean[k]) + g.peak * double(frame_.direction[k]);
        sums.moments.add_line(base, make_vec3d(frame_.direction), -0.5 * g.density * sum.moment[0],
                              -0.5 * g.density * sum.moment[1], -0.5 * g.density * sum.moment[2]);
    }

    TileGradients& tile_;
    const Ray* ray_ = nullptr;
    const float* rgba_ = nullptr;
    const float* d_rgba_ = nullptr;
    ObjectFrame frame_;
    std::vector<RaySums> sums_;  // the ray's Gaussians so far, in the order the march entered them
    std::vector<double> ends_;   // a step's exp(−r² z²) at its end, one per Gaussian of the field
};

// Replays the tile's rays in packets of neighbours, as the render traces them.
void backward_tile(const Scene& scene, const TrainableCloud& cloud, const CameraDesc& camera,
                   const RenderSettings& settings, PixelGradients pixels, int x0, int x1, int y0, int y1,
                   float* gradients) {
    TileGradients tile(scene, cloud, gradients);
    std::vector<RayBackward> lanes(kPacketSize, RayBackward(tile));
    MarchObserver* observers[kPacketSize];
    for (int i = 0; i < kPacketSize; ++i) observers[i] = &lanes[i];
    Horizon horizon;
    for_each_ray_packet(camera, pixels, x0, x1, y0, y1, [&](const Ray* rays, const size_t* indices, int count) {
        for (int i = 0; i < count; ++i)
            lanes[i].start(rays[i], pixels.rgba + 4 * indices[i], pixels.d_rgba + 4 * indices[i]);
        GaussianSegment segments[kPacketSize];
        march_volume(scene, rays, count, settings, observers, segments, &horizon);
        for (int i = 0; i < count; ++i) lanes[i].finish();
    });
    tile.finish();
}

}  // namespace

void backward_volume(const Scene& scene, const TrainableCloud& cloud, const CameraDesc& camera,
                     const RenderSettings& settings, PixelGradients pixels, CloudGradients out) {
    backward_tiles(cloud, camera, settings, [&](int x0, int x1, int y0, int y1, float* gradients) {
        backward_tile(scene, cloud, camera, settings, pixels, x0, x1, y0, y1, gradients);
    }, out);
}

}  // namespace splatray
