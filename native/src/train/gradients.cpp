#include "train/gradients.h"

#include <algorithm>
#include <cmath>
#include <vector>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include "math/sh.h"
#include "render/integrator.h"

namespace splatray {

ActivatedGaussian::ActivatedGaussian(const TrainableCloud& cloud, size_t i) {
    const float* q = cloud.rotations + 4 * i;
    quaternion_norm = std::sqrt(double(q[0]) * q[0] + double(q[1]) * q[1] + double(q[2]) * q[2] + double(q[3]) * q[3]);
    for (int c = 0; c < 4; ++c) quaternion[c] = q[c] / quaternion_norm;
    const double w = quaternion[0], x = quaternion[1], y = quaternion[2], z = quaternion[3];
    const double r[3][3] = {{1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)},
                            {2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)},
                            {2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)}};
    std::copy(&r[0][0], &r[0][0] + 9, &rotation[0][0]);
    for (int k = 0; k < 3; ++k) scale[k] = std::exp(double(cloud.log_scales[3 * i + k]));
    opacity = 1 / (1 + std::exp(-double(cloud.opacity_logits[i])));
    mean = make_vec3d(Vec3(cloud.means + 3 * i));
}

Vec3d ActivatedGaussian::whiten(const Vec3d& v) const {
    Vec3d out;
    for (int k = 0; k < 3; ++k)
        out[k] = (rotation[0][k] * v.x + rotation[1][k] * v.y + rotation[2][k] * v.z) / scale[k];
    return out;
}

Vec3d ActivatedGaussian::offset(Vec3 origin, Vec3 direction, double t) const {
    Vec3d p;
    for (int k = 0; k < 3; ++k) p[k] = double(origin[k]) - mean[k] + t * double(direction[k]);
    return p;
}

void DistanceMoments::add_point(double d_distance, const Vec3d& offset) {
    for (int j = 0; j < 3; ++j) {
        first[j] += d_distance * offset[j];
        for (int k = 0; k < 3; ++k) second[j][k] += d_distance * offset[j] * offset[k];
    }
}

void DistanceMoments::add_line(const Vec3d& base, const Vec3d& direction, double w0, double w1, double w2) {
    for (int j = 0; j < 3; ++j) {
        first[j] += w0 * base[j] + w1 * direction[j];
        for (int k = 0; k < 3; ++k)
            second[j][k] += w0 * base[j] * base[k] + w1 * (base[j] * direction[k] + direction[j] * base[k]) +
                            w2 * direction[j] * direction[k];
    }
}

namespace {

// dL/dq of the raw quaternion q, given dL/dR of R(q/|q|).
void quaternion_gradient(const ActivatedGaussian& g, const double dR[3][3], float* out) {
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

}  // namespace

void accumulate_distance_gradient(const ActivatedGaussian& g, const DistanceMoments& m, float* slot) {
    // With W = S⁻¹Rᵀ and r_k column k of R, D² = |W p|² = Σ_k (r_k · p)² / s_k², so per point
    // dD²/dμ = −2 Wᵀ W p, dD²/dlog s_k = −2 (W p)_k², dD²/dR_jk = 2 (W p)_k p_j / s_k: linear in p and p pᵀ.
    const Vec3d white_first = g.whiten(m.first);
    double white_second[3][3];  // W · second: column j is W times column j (second is symmetric: row j)
    for (int j = 0; j < 3; ++j) {
        const Vec3d column = g.whiten(Vec3d{m.second[j][0], m.second[j][1], m.second[j][2]});
        for (int k = 0; k < 3; ++k) white_second[k][j] = column[k];
    }
    double d_rotation[3][3];
    for (int k = 0; k < 3; ++k) {
        const double s = g.scale[k];
        double squared = 0;  // (W second Wᵀ)_kk
        for (int j = 0; j < 3; ++j) {
            squared += white_second[k][j] * g.rotation[j][k] / s;
            d_rotation[j][k] = 2 * white_second[k][j] / s;
        }
        slot[GradientSlot::log_scale + k] += float(-2 * squared);
    }
    for (int j = 0; j < 3; ++j) {
        double d_mean = 0;
        for (int k = 0; k < 3; ++k) d_mean += g.rotation[j][k] / g.scale[k] * white_first[k];
        slot[GradientSlot::mean + j] += float(-2 * d_mean);
    }
    quaternion_gradient(g, d_rotation, slot + GradientSlot::rotation);
}

void accumulate_color_gradient(const float* basis, int sh_count, Vec3 color, const double d_color[3], float* slot) {
    for (int c = 0; c < 3; ++c) {
        if (!(color[c] > 0)) continue;  // clamped at 0: no gradient
        for (int k = 0; k < sh_count; ++k) slot[GradientSlot::sh + 3 * k + c] += float(d_color[c] * basis[k]);
    }
}

void ObjectFrame::enter(const Scene& scene, const Ray& ray, uint32_t instance_id, int sh_degree) {
    if (instance_id == instance) return;
    const Instance& object = scene.instance(instance_id);
    instance = instance_id;
    origin = object.world_to_object.point(ray.origin);
    direction = object.world_to_object.vector(ray.direction);
    sh_basis(sh_degree, normalize(direction), basis);
}

namespace {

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

void backward_tiles(const TrainableCloud& cloud, const CameraDesc& camera, const RenderSettings& settings,
                    const TileBackward& tile_backward, CloudGradients out) {
    const size_t stride = size_t(GradientSlot::stride((cloud.sh_degree + 1) * (cloud.sh_degree + 1)));
    const int threads = settings.threads > 0 ? settings.threads : tbb::this_task_arena::max_concurrency();
    // Blocks, not threads, own buffers and are summed in order, so that a training run is reproducible; tiles
    // are interleaved over the blocks so that they cost alike. Memory: blocks × N × stride floats.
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
                tile_backward(x0, x1, y0, y1, buffer.data());
            }
        });
        reduce_gradients(buffers, cloud, out);
    });
}

}  // namespace splatray
