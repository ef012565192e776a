#include "train/backward.h"

#include <algorithm>
#include <cmath>
#include <optional>
#include <vector>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include "math/sh.h"
#include "render/integrator.h"
#include "render/methods.h"

namespace splatray {
namespace {

// One Gaussian's slot in a thread's gradient buffer: every parameter's gradient, then its compositing weight.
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

// A Gaussian's activated parameters in double, and where a ray passes closest to it (in its whitened space).
// Rays are in the cloud's object space. By the envelope theorem the peak t* may be held fixed when
// differentiating D² = |u|², u = S⁻¹Rᵀ(o + t* d − μ): dD²/dt* is zero there.
struct PeakGeometry {
    double quaternion[4];  // unit w,x,y,z
    double quaternion_norm;
    double rotation[3][3];  // columns are the principal axes
    double scale[3];
    double opacity;
    Vec3d offset;    // p = o + t* d − μ
    Vec3d whitened;  // u = S⁻¹Rᵀ p

    PeakGeometry(const TrainableCloud& cloud, size_t i, Vec3 origin, Vec3 direction) {
        const float* q = cloud.rotations + 4 * i;
        quaternion_norm = std::sqrt(double(q[0]) * q[0] + double(q[1]) * q[1] + double(q[2]) * q[2] +
                                    double(q[3]) * q[3]);
        for (int c = 0; c < 4; ++c) quaternion[c] = q[c] / quaternion_norm;
        set_rotation();
        for (int k = 0; k < 3; ++k) scale[k] = std::exp(double(cloud.log_scales[3 * i + k]));
        opacity = 1 / (1 + std::exp(-double(cloud.opacity_logits[i])));
        const Vec3d mean = make_vec3d(Vec3(cloud.means + 3 * i));
        const Vec3d from_mean{origin.x - mean.x, origin.y - mean.y, origin.z - mean.z};
        const Vec3d d = make_vec3d(direction);
        const Vec3d o_white = whiten(from_mean), d_white = whiten(d);
        const double peak = -dot(o_white, d_white) / dot(d_white, d_white);
        for (int k = 0; k < 3; ++k) {
            offset[k] = from_mean[k] + peak * d[k];
            whitened[k] = o_white[k] + peak * d_white[k];
        }
    }

    double squared_distance() const { return dot(whitened, whitened); }

private:
    void set_rotation() {
        const double w = quaternion[0], x = quaternion[1], y = quaternion[2], z = quaternion[3];
        const double r[3][3] = {{1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)},
                                {2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)},
                                {2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)}};
        std::copy(&r[0][0], &r[0][0] + 9, &rotation[0][0]);
    }
    // S⁻¹Rᵀ v
    Vec3d whiten(const Vec3d& v) const {
        Vec3d out;
        for (int k = 0; k < 3; ++k)
            out[k] = (rotation[0][k] * v.x + rotation[1][k] * v.y + rotation[2][k] * v.z) / scale[k];
        return out;
    }
};

// dL/dq of the raw quaternion q, given dL/dR of R(q/|q|).
void quaternion_gradient(const PeakGeometry& g, const double dR[3][3], float* out) {
    const double w = g.quaternion[0], x = g.quaternion[1], y = g.quaternion[2], z = g.quaternion[3];
    const double unit[4] = {
        2 * (-z * dR[0][1] + y * dR[0][2] + z * dR[1][0] - x * dR[1][2] - y * dR[2][0] + x * dR[2][1]),
        2 * (y * dR[0][1] + z * dR[0][2] + y * dR[1][0] - 2 * x * dR[1][1] - w * dR[1][2] + z * dR[2][0] +
             w * dR[2][1] - 2 * x * dR[2][2]),
        2 * (-2 * y * dR[0][0] + x * dR[0][1] + w * dR[0][2] + x * dR[1][0] + z * dR[1][2] - w * dR[2][0] +
             z * dR[2][1] - 2 * y * dR[2][2]),
        2 * (-2 * z * dR[0][0] - w * dR[0][1] + x * dR[0][2] + w * dR[1][0] - 2 * z * dR[1][1] + y * dR[1][2] +
             x * dR[2][0] + y * dR[2][1])};
    // Through the normalisation: the radial component has no effect.
    double radial = 0;
    for (int c = 0; c < 4; ++c) radial += unit[c] * g.quaternion[c];
    for (int c = 0; c < 4; ++c) out[c] += float((unit[c] - radial * g.quaternion[c]) / g.quaternion_norm);
}

// Adds dL/d(parameters) of one Gaussian for dL/dalpha at its peak on a ray. alpha_max clamps with a zero gradient.
void accumulate_alpha_gradient(const PeakGeometry& g, double d_alpha, float alpha_max, float* slot) {
    const double alpha = g.opacity * std::exp(-0.5 * g.squared_distance());
    if (!(alpha < alpha_max)) return;
    slot[GradientSlot::opacity] += float(d_alpha * alpha * (1 - g.opacity));  // sigmoid'
    const double d_distance = -0.5 * alpha * d_alpha;                            // dL/dD²
    double d_rotation[3][3];
    for (int k = 0; k < 3; ++k) {
        const double u = g.whitened[k], s = g.scale[k];
        slot[GradientSlot::log_scale + k] += float(-2 * d_distance * u * u);
        for (int j = 0; j < 3; ++j) {
            // D² = sum_k (r_k · p)² / s_k² with r_k = column k of R
            slot[GradientSlot::mean + j] += float(-2 * d_distance * g.rotation[j][k] * u / s);
            d_rotation[j][k] = 2 * d_distance * u / s * g.offset[j];
        }
    }
    quaternion_gradient(g, d_rotation, slot + GradientSlot::rotation);
}

// Replays one ray's compositing and differentiates each hit from the final colour and transmittance:
// with C_≤i the colour after hit i, dC/dalpha_i = T_i c_i − (C − C_≤i) / (1 − alpha_i) and
// dA/dalpha_i = T / (1 − alpha_i).
class BackwardSink final : public HitSink {
public:
    BackwardSink(const Scene& scene, const TrainableCloud& cloud, const Ray& ray, const RenderSettings& settings,
                 const float* rgba, const float* d_rgba, float* gradients)
        : scene_(scene), cloud_(cloud), ray_(ray), settings_(settings), compositor_(scene, ray, settings),
          rgba_(rgba), d_rgba_(d_rgba), gradients_(gradients), stride_(GradientSlot::stride((cloud.sh_degree + 1) *
                                                                                           (cloud.sh_degree + 1))) {}

    bool composite(const GaussianHit& hit) override {
        const float transmittance = compositor_.segment.transmittance;
        const bool more = compositor_.add(hit);
        differentiate(hit, transmittance);
        return more;
    }
    float transmittance() const override { return compositor_.segment.transmittance; }

private:
    void differentiate(const GaussianHit& hit, float transmittance) {
        const Instance& instance = scene_.instance(hit.instance);
        if (hit.instance != cached_instance_) {
            cached_instance_ = hit.instance;
            origin_ = instance.world_to_object.point(ray_.origin);
            direction_ = instance.world_to_object.vector(ray_.direction);
            // The SH basis depends on the view direction only: once per ray and instance.
            sh_basis(cloud_.sh_degree, normalize(direction_), basis_);
        }
        float* slot = gradients_ + size_t(hit.index) * size_t(stride_);
        const double weight = double(transmittance) * hit.alpha;
        slot[GradientSlot::weight] += float(weight);

        // The colour exactly as the compositor computed it, and its SH gradient.
        const float* basis = basis_;
        const int sh_count = (cloud_.sh_degree + 1) * (cloud_.sh_degree + 1);
        const float* coefficients = cloud_.sh + size_t(hit.index) * 3 * size_t(sh_count);
        Vec3 color(0.5f, 0.5f, 0.5f);
        for (int k = 0; k < sh_count; ++k) color += Vec3(coefficients + 3 * k) * basis[k];
        const Vec3 accumulated = compositor_.segment.radiance;  // C_≤i
        const double inv_survival = 1.0 / (1.0 - double(hit.alpha));
        double d_alpha = d_rgba_[3] * (1.0 - double(rgba_[3])) * inv_survival;
        for (int c = 0; c < 3; ++c) {
            if (!(color[c] > 0)) continue;  // clamped at 0: no gradient, and it adds nothing to C
            const double d_color = d_rgba_[c] * weight;
            for (int k = 0; k < sh_count; ++k) slot[GradientSlot::sh + 3 * k + c] += float(d_color * basis[k]);
            d_alpha += d_rgba_[c] * transmittance * color[c];
        }
        for (int c = 0; c < 3; ++c)
            d_alpha -= d_rgba_[c] * (double(rgba_[c]) - double(accumulated[c])) * inv_survival;

        const PeakGeometry geometry(cloud_, hit.index, origin_, direction_);
        accumulate_alpha_gradient(geometry, d_alpha, settings_.alpha_max, slot);
    }

    const Scene& scene_;
    const TrainableCloud& cloud_;
    const Ray& ray_;
    const RenderSettings& settings_;
    Compositor compositor_;
    const float* rgba_;
    const float* d_rgba_;
    float* gradients_;
    int stride_;
    uint32_t cached_instance_ = kInvalidId;
    Vec3 origin_, direction_;
    float basis_[16];
};

// Differentiates one tile's rays, kPacketSize at a time (traced together, as the render traces them).
void backward_tile(const Scene& scene, const TrainableCloud& cloud, const CameraDesc& camera,
                   const RenderSettings& settings, PixelGradients pixels, int x0, int x1, int y0, int y1,
                   float* gradients) {
    Ray rays[kPacketSize];
    std::optional<BackwardSink> sinks[kPacketSize];
    HitSink* sink_pointers[kPacketSize];
    int count = 0;
    Horizon horizon;
    const auto trace = [&] {
        SurfaceHit surfaces[kPacketSize];
        uint32_t traversals[kPacketSize];
        traverse_kbuffer(scene, rays, count, settings, sink_pointers, surfaces, traversals, &horizon);
        count = 0;
    };
    for (int y = y0; y < y1; ++y)
        for (int x = x0; x < x1; ++x) {
            const size_t pixel = size_t(y) * size_t(camera.width) + size_t(x);
            const float* d_rgba = pixels.d_rgba + 4 * pixel;
            if (d_rgba[0] == 0 && d_rgba[1] == 0 && d_rgba[2] == 0 && d_rgba[3] == 0) continue;
            // The ray of a one-sample render: the pixel centre, the lens centre.
            rays[count] = camera.generate(float(x) + 0.5f, float(y) + 0.5f, 0.5f, 0.5f);
            sinks[count].emplace(scene, cloud, rays[count], settings, pixels.rgba + 4 * pixel, d_rgba, gradients);
            sink_pointers[count] = &*sinks[count];
            if (++count == kPacketSize) trace();
        }
    if (count > 0) trace();
}

// Sums the blocks' buffers into the caller's arrays in block order, Gaussians in parallel.
void reduce_gradients(const std::vector<std::vector<float>>& buffers, const TrainableCloud& cloud,
                      CloudGradients out) {
    const int sh_values = 3 * (cloud.sh_degree + 1) * (cloud.sh_degree + 1);
    const size_t stride = size_t(GradientSlot::stride(sh_values / 3));
    tbb::parallel_for(tbb::blocked_range<size_t>(0, cloud.count), [&](const tbb::blocked_range<size_t>& range) {
        std::vector<float> sum(stride);
        for (size_t i = range.begin(); i != range.end(); ++i) {
            std::fill(sum.begin(), sum.end(), 0.0f);
            for (const std::vector<float>& buffer : buffers)
                for (size_t v = 0; v < stride; ++v) sum[v] += buffer[i * stride + v];
            std::copy_n(&sum[GradientSlot::mean], 3, out.means + 3 * i);
            std::copy_n(&sum[GradientSlot::log_scale], 3, out.log_scales + 3 * i);
            std::copy_n(&sum[GradientSlot::rotation], 4, out.rotations + 4 * i);
            out.opacity_logits[i] = sum[GradientSlot::opacity];
            out.weights[i] = sum[GradientSlot::weight];
            std::copy_n(&sum[GradientSlot::sh], sh_values, out.sh + size_t(sh_values) * i);
        }
    });
}

}  // namespace

void backward_kbuffer(const Scene& scene, const TrainableCloud& cloud, const CameraDesc& camera,
                      const RenderSettings& settings, PixelGradients pixels, CloudGradients out) {
    const size_t stride = size_t(GradientSlot::stride((cloud.sh_degree + 1) * (cloud.sh_degree + 1)));
    const int threads = settings.threads > 0 ? settings.threads : tbb::this_task_arena::max_concurrency();
    // One gradient buffer per block of tiles, no atomics or locks; block b takes tiles b, b + blocks, ...
    // (interleaved, so that the blocks cost alike). Blocks, not threads, own buffers and are summed in order:
    // the gradients do not depend on scheduling, so a training run is reproducible.
    const int blocks = threads;
    std::vector<std::vector<float>> buffers(static_cast<size_t>(blocks));
    const int tiles = tile_count(camera), tiles_x = (camera.width + kTileSize - 1) / kTileSize;
    tbb::task_arena arena(threads);
    arena.execute([&] {
        tbb::parallel_for(0, blocks, [&](int block) {
            std::vector<float>& buffer = buffers[size_t(block)];
            buffer.assign(cloud.count * stride, 0.0f);
            for (int tile = block; tile < tiles; tile += blocks) {
                const int x0 = (tile % tiles_x) * kTileSize, y0 = (tile / tiles_x) * kTileSize;
                const int x1 = std::min(x0 + kTileSize, camera.width), y1 = std::min(y0 + kTileSize, camera.height);
                backward_tile(scene, cloud, camera, settings, pixels, x0, x1, y0, y1, buffer.data());
            }
        });
        reduce_gradients(buffers, cloud, out);
    });
}

}  // namespace splatray
