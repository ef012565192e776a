// What the backward passes (kbuffer, volume) share: the per-Gaussian gradient slots and the per-block buffers
// they are summed in, the camera rays they replay, and the chain rule from a Gaussian's response and colour to
// its parameters. docs/training.md derives the gradients.
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <vector>

#include "render/settings.h"
#include "train/backward.h"

namespace splatray {

// One Gaussian's slot in a block's gradient buffer: every parameter's gradient, then its compositing weight.
struct GradientSlot {
    static constexpr int mean = 0, log_scale = 3, rotation = 6, opacity = 10, weight = 11, sh = 12;
    static int stride(int sh_count) { return sh + 3 * sh_count; }
};

struct Vec3d {
    double x = 0, y = 0, z = 0;
    double operator[](int i) const { return (&x)[i]; }
    double& operator[](int i) { return (&x)[i]; }
};
inline Vec3d make_vec3d(Vec3 v) { return {v.x, v.y, v.z}; }
inline double dot(const Vec3d& a, const Vec3d& b) { return a.x * b.x + a.y * b.y + a.z * b.z; }

// A Gaussian's activated parameters, in double, from the optimiser's unconstrained ones.
struct ActivatedGaussian {
    ActivatedGaussian(const TrainableCloud& cloud, size_t i);

    double quaternion[4];  // unit w,x,y,z
    double quaternion_norm;
    double rotation[3][3];  // R: columns are the principal axes
    double scale[3];
    double opacity;
    Vec3d mean;

    Vec3d whiten(const Vec3d& v) const;  // S⁻¹Rᵀ v
    // p = o + t d − μ, the offset from the mean of the point at t on a ray (in the cloud's object space).
    Vec3d offset(Vec3 origin, Vec3 direction, double t) const;
};

// The moments, over the points x at which a Gaussian's squared Mahalanobis distance D² = |S⁻¹Rᵀ p|²
// (p = x − μ) enters the loss, of dL/dD²: first = Σ (dL/dD²) p, second = Σ (dL/dD²) p pᵀ. D² is quadratic in
// p, so its gradient on the mean, scales and rotation is linear in these: a kbuffer hit adds one point (its
// peak), a volume step integrates them along its piece of the ray.
struct DistanceMoments {
    Vec3d first;
    double second[3][3] = {};

    void add_point(double d_distance, const Vec3d& offset);
    // Points base + z·direction weighted by w(z), given w0, w1, w2 = ∫ w(z) z^n dz for n = 0, 1, 2.
    void add_line(const Vec3d& base, const Vec3d& direction, double w0, double w1, double w2);
};

// Adds dL/d(mean, log-scales, raw quaternion) for the moments to a slot.
void accumulate_distance_gradient(const ActivatedGaussian& g, const DistanceMoments& moments, float* slot);

// Adds dL/d(SH coefficients) for dL/dcolour `d_color` of a colour max(0, 0.5 + Σ_k c_k Y_k): a channel clamped at 0
// has none.
void accumulate_color_gradient(const float* basis, int sh_count, Vec3 color, const double d_color[3], float* slot);

// What a tile's rays add up per Gaussian through its geometry: the moments of dL/dD² (linear in what each ray
// adds), and for the volume method dL/d ln σ. The chain rule from there to the parameters (accumulate_distance_
// gradient) then runs once per Gaussian and tile instead of once per hit or step, and each Gaussian the tile's rays
// meet is activated once for all of them (activation and the chain rule per hit were a quarter of training).
class TileSums {
public:
    struct Sums {
        ActivatedGaussian gaussian;
        DistanceMoments moments;
        double d_log_density = 0;
        uint32_t index;
    };
    explicit TileSums(const TrainableCloud& cloud) : cloud_(cloud), position_(cloud.count, 0) {}

    // The tile's sums for Gaussian `index`.
    Sums& sums(uint32_t index) {
        uint32_t& n = position_[index];
        if (n == 0) {
            sums_.push_back(Sums{ActivatedGaussian(cloud_, index), {}, 0, index});
            n = uint32_t(sums_.size());
        }
        return sums_[n - 1];
    }
    // visit(sums) for each Gaussian the tile's rays reached, then the tile is empty.
    template <typename Visit>
    void drain(Visit&& visit) {
        for (const Sums& sums : sums_) {
            position_[sums.index] = 0;
            visit(sums);
        }
        sums_.clear();
    }

private:
    const TrainableCloud& cloud_;
    std::vector<uint32_t> position_;  // per Gaussian: 1 + its position in sums_, 0 if the tile has none
    std::vector<Sums> sums_;
};

// A ray in a cloud instance's object space, where the Gaussians and their SH live; entering the same instance
// again costs nothing (the SH basis depends on the view direction only: once per ray and instance).
struct ObjectFrame {
    void enter(const Scene& scene, const Ray& ray, uint32_t instance_id, int sh_degree);

    uint32_t instance = kInvalidId;
    Vec3 origin, direction;
    float basis[16];
};

// The ray of a one-sample render through pixel (x, y): the pixel centre, the lens centre.
inline Ray pixel_ray(const CameraDesc& camera, int x, int y) {
    return camera.generate(float(x) + 0.5f, float(y) + 0.5f, 0.5f, 0.5f);
}

// The rays of tile [x0,x1) × [y0,y1) whose pixels have a gradient, in packets of up to kPacketSize neighbours
// in row order (replayed together, as the render traces them): packet(rays, pixels, count) for each, pixels
// their indices in the image.
template <typename Packet>
void for_each_ray_packet(const CameraDesc& camera, PixelGradients pixels, int x0, int x1, int y0, int y1,
                         Packet&& packet) {
    Ray rays[kPacketSize];
    size_t indices[kPacketSize];
    int count = 0;
    for (int y = y0; y < y1; ++y)
        for (int x = x0; x < x1; ++x) {
            const size_t pixel = size_t(y) * size_t(camera.width) + size_t(x);
            const float* d_rgba = pixels.d_rgba + 4 * pixel;
            if (d_rgba[0] == 0 && d_rgba[1] == 0 && d_rgba[2] == 0 && d_rgba[3] == 0) continue;
            rays[count] = pixel_ray(camera, x, y);
            indices[count] = pixel;
            if (++count == kPacketSize) {
                packet(rays, indices, count);
                count = 0;
            }
        }
    if (count > 0) packet(rays, indices, count);
}

// Differentiates tile [x0,x1) × [y0,y1), adding into `gradients` (a block's buffer of slots).
using TileBackward = std::function<void(int x0, int x1, int y0, int y1, float* gradients)>;

// Runs `tile` over the camera's tiles and writes the summed gradients into `out`. The tiles are dealt to
// `threads` blocks in turn (tile b, b + blocks, ...), each block adds into its own buffer (no atomics, no lock),
// and the buffers are summed in block order: the gradients do not depend on scheduling.
void backward_tiles(const TrainableCloud& cloud, const CameraDesc& camera, const RenderSettings& settings,
                    const TileBackward& tile, CloudGradients out);

}  // namespace splatray
