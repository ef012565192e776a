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

// Replays rays of one tile and adds their gradients into a block's buffer. The colour's chain rule runs once per
// Gaussian and ray, when the ray's march is over; the geometry's and density's once per Gaussian and tile.
class VolumeBackward final : public MarchObserver {
public:
    VolumeBackward(const Scene& scene, const TrainableCloud& cloud, const RenderSettings& settings, float* gradients)
        : scene_(scene), cloud_(cloud), settings_(settings), gradients_(gradients),
          sh_count_((cloud.sh_degree + 1) * (cloud.sh_degree + 1)), stride_(GradientSlot::stride(sh_count_)),
          tile_slot_(cloud.count, 0) {}

    // The chain rule from the tile's sums to the parameters, once per Gaussian and tile (the sums are linear in
    // what each ray adds: DistanceMoments in the cloud's object space, and dL/d ln σ).
    void finish_tile() {
        for (const TileSums& sums : tile_sums_) {
            tile_slot_[sums.index] = 0;
            float* slot = gradients_ + size_t(sums.index) * size_t(stride_);
            // The density σ = density_scale · −ln(1 − min(o, 0.99)) / (sqrt(2π) (s_x s_y s_z)^(1/3)),
            // o = sigmoid(logit): d ln σ / dlogit = o / −ln(1 − o) (−ln(1 − sigmoid) is softplus), zero where the
            // opacity is clamped.
            const ActivatedGaussian gaussian(cloud_, sums.index);
            if (gaussian.opacity < kDensityOpacityMax)
                slot[GradientSlot::opacity] +=
                    float(sums.d_log_density * gaussian.opacity / -std::log1p(-gaussian.opacity));
            for (int k = 0; k < 3; ++k) slot[GradientSlot::log_scale + k] += float(-sums.d_log_density / 3);
            accumulate_distance_gradient(gaussian, sums.moments, slot);
        }
        tile_sums_.clear();
    }

    void differentiate(const Ray& ray, const float* rgba, const float* d_rgba) {
        ray_ = &ray;
        rgba_ = rgba;
        d_rgba_ = d_rgba;
        frame_ = ObjectFrame{};
        march_volume(scene_, ray, settings_, this);
        for (const RaySums& sum : sums_)
            if (sum.weight > 0) accumulate(sum);
        sums_.clear();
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
            const double ga = za == sum.z_end ? sum.g_end : std::exp(-r2 * za * za), gb = std::exp(-r2 * zb * zb);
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
        frame_.enter(scene_, *ray_, g.instance, cloud_.sh_degree);
        float* slot = gradients_ + size_t(g.index) * size_t(stride_);
        slot[GradientSlot::weight] += float(sum.weight);
        const double d_color[3] = {d_rgba_[0] * sum.weight, d_rgba_[1] * sum.weight, d_rgba_[2] * sum.weight};
        accumulate_color_gradient(frame_.basis, sh_count_, g.color, d_color, slot);

        // dL/d ln σ = Σ dL/dτ · τ; the integrand is density · exp(−rate² z²) = σ' exp(−D²(t)/2): dL/dD² at t is
        // −density exp(−rate² z²) dL/dτ / 2, at the offset p(t) = p(peak) + z d from the mean. Both add up over
        // the tile's rays (finish_tile).
        uint32_t& n = tile_slot_[g.index];
        if (n == 0) {
            tile_sums_.push_back(TileSums{});
            tile_sums_.back().index = g.index;
            n = uint32_t(tile_sums_.size());
        }
        TileSums& sums = tile_sums_[n - 1];
        sums.d_log_density += g.density * sum.moment[0];
        const float* mean = cloud_.means + 3 * size_t(g.index);
        Vec3d base;
        for (int k = 0; k < 3; ++k)
            base[k] = double(frame_.origin[k]) - double(mean[k]) + g.peak * double(frame_.direction[k]);
        sums.moments.add_line(base, make_vec3d(frame_.direction), -0.5 * g.density * sum.moment[0],
                              -0.5 * g.density * sum.moment[1], -0.5 * g.density * sum.moment[2]);
    }

    const Scene& scene_;
    const TrainableCloud& cloud_;
    const RenderSettings& settings_;
    float* gradients_;
    int sh_count_, stride_;
    const Ray* ray_ = nullptr;
    const float* rgba_ = nullptr;
    const float* d_rgba_ = nullptr;
    ObjectFrame frame_;
    std::vector<RaySums> sums_;  // the ray's Gaussians so far, in the order the march entered them
    // What the tile's rays add up per Gaussian for its geometry and density.
    struct TileSums {
        DistanceMoments moments;
        double d_log_density = 0;
        uint32_t index = 0;
    };
    std::vector<uint32_t> tile_slot_;  // per Gaussian: 1 + its position in tile_sums_, 0 if the tile has none
    std::vector<TileSums> tile_sums_;
};

}  // namespace

void backward_volume(const Scene& scene, const TrainableCloud& cloud, const CameraDesc& camera,
                     const RenderSettings& settings, PixelGradients pixels, CloudGradients out) {
    backward_tiles(cloud, camera, settings, [&](int x0, int x1, int y0, int y1, float* gradients) {
        VolumeBackward backward(scene, cloud, settings, gradients);
        for (int y = y0; y < y1; ++y)
            for (int x = x0; x < x1; ++x) {
                const size_t pixel = size_t(y) * size_t(camera.width) + size_t(x);
                const float* d_rgba = pixels.d_rgba + 4 * pixel;
                if (d_rgba[0] == 0 && d_rgba[1] == 0 && d_rgba[2] == 0 && d_rgba[3] == 0) continue;
                backward.differentiate(pixel_ray(camera, x, y), pixels.rgba + 4 * pixel, d_rgba);
            }
        backward.finish_tile();
    }, out);
}

}  // namespace splatray
