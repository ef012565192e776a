#include "render/integrator.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include "render/methods.h"
#include "render/path.h"
#include "render/sampler.h"

namespace splatray {
namespace {

uint32_t hash(uint32_t x) {
    x ^= x >> 16; x *= 0x7feb352dU; x ^= x >> 15; x *= 0x846ca68bU; x ^= x >> 16;
    return x;
}

float fract(float x) { return x - std::floor(x); }

// Sample `index` of a 4D low-discrepancy (R4) sequence, rotated per pixel so that pixels decorrelate.
void sample_4d(uint32_t index, uint32_t pixel_seed, float out[4]) {
    // The golden ratio's generalisation to d = 4: 1/g^i with g the real root of x^5 = x + 1.
    static constexpr float alpha[4] = {0.8566748839f, 0.7338918566f, 0.6287067210f, 0.5385972572f};
    for (int d = 0; d < 4; ++d) {
        const float rotation = float(hash(pixel_seed * 4 + uint32_t(d)) >> 8) * (1.0f / 16777216.0f);
        out[d] = fract(rotation + alpha[d] * float(index));
    }
}

struct PixelSum {
    Vec3 radiance, normal, albedo;
    float alpha = 0, gaussian_alpha = 0, surface_coverage = 0, depth_sum = 0, depth_weight = 0;
    double luminance = 0, luminance_squared = 0;  // for adaptive sampling
    uint32_t composited = 0, samples = 0;
    bool done = false;

    void add(const PathSample& s) {
        radiance += s.radiance;
        normal += s.normal;
        albedo += s.albedo;
        alpha += s.alpha;
        gaussian_alpha += s.gaussian_alpha;
        surface_coverage += s.surface_coverage;
        depth_sum += s.depth_sum;
        depth_weight += s.depth_weight;
        const double y = 0.2126 * s.radiance.x + 0.7152 * s.radiance.y + 0.0722 * s.radiance.z;
        luminance += y;
        luminance_squared += y * y;
        composited += s.composited;
        ++samples;
    }
    // The standard error of the mean luminance, relative to it (with a floor so that black pixels converge).
    bool converged(float threshold) const {
        const double n = samples, mean = luminance / n, variance = std::max(0.0, luminance_squared / n - mean * mean);
        return std::sqrt(variance / n) <= threshold * std::max(mean, 1e-2);
    }
};

// Pixel blocks whose rays are traced together, one packet per sample.
constexpr int kPacketWidth = 4, kPacketHeight = 2;
static_assert(kPacketWidth * kPacketHeight == kPacketSize, "a pixel block fills one packet");
constexpr int kAdaptiveCheckInterval = 8;

// Renders the pixels [x0,x1) x [y0,y1) of one block.
void render_block(const Scene& scene, const CameraDesc& camera, const RenderSettings& settings, int x0, int x1,
                  int y0, int y1, Film& film, RenderStats& stats, Horizon& horizon) {
    int px[kPacketSize], py[kPacketSize], count = 0;
    uint32_t seeds[kPacketSize];
    for (int y = y0; y < y1; ++y)
        for (int x = x0; x < x1; ++x) {
            px[count] = x;
            py[count] = y;
            seeds[count++] = hash(uint32_t(y * camera.width + x) ^ hash(settings.seed));
        }
    PixelSum sums[kPacketSize];
    for (int s = 0; s < settings.spp; ++s) {
        Ray rays[kPacketSize];
        int lanes[kPacketSize], active = 0;
        for (int i = 0; i < count; ++i) {
            if (sums[i].done) continue;
            float u[4] = {0.5f, 0.5f, 0.5f, 0.5f};  // one sample: the pixel centre and the lens centre
            if (settings.spp > 1) sample_4d(uint32_t(s), seeds[i], u);
            rays[active] = camera.generate(float(px[i]) + u[0], float(py[i]) + u[1], u[2], u[3]);
            rays[active].seed = hash(seeds[i] + uint32_t(s) * 0x9e3779b9U);
            lanes[active++] = i;
        }
        if (active == 0) break;
        GaussianSegment segments[kPacketSize];
        trace_gaussians(scene, rays, active, settings, segments, &horizon);
        for (int j = 0; j < active; ++j) {
            PixelSum& sum = sums[lanes[j]];
            Sampler sampler(seeds[lanes[j]], uint32_t(s));
            const PathSample sample = trace_path(scene, rays[j], segments[j], settings, sampler);
            sum.add(sample);
            stats.composited += sample.composited;
            stats.traversals += sample.traversals;
            ++stats.rays;
            if (settings.adaptive_threshold > 0 && int(sum.samples) >= settings.adaptive_min_samples &&
                sum.samples % kAdaptiveCheckInterval == 0)
                sum.done = sum.converged(settings.adaptive_threshold);
        }
    }
    for (int i = 0; i < count; ++i) {
        const PixelSum& sum = sums[i];
        const size_t pixel = size_t(py[i]) * camera.width + px[i];
        const float inv = 1.0f / float(std::max(sum.samples, 1u));
        const float rgba[4] = {sum.radiance.x, sum.radiance.y, sum.radiance.z, sum.alpha};
        for (int c = 0; c < 4; ++c) film.rgba[4 * pixel + c] = rgba[c] * inv;
        for (int c = 0; c < 3; ++c) {
            film.normal[3 * pixel + c] = sum.normal[c] * inv;
            film.albedo[3 * pixel + c] = sum.albedo[c] * inv;
        }
        film.depth[pixel] = sum.depth_weight > 0 ? sum.depth_sum / sum.depth_weight : std::numeric_limits<float>::infinity();
        film.gaussian_alpha[pixel] = sum.gaussian_alpha * inv;
        film.surface_coverage[pixel] = sum.surface_coverage * inv;
        film.hits[pixel] = int32_t(sum.composited);
        film.samples[pixel] = int32_t(sum.samples);
    }
}

}  // namespace

RenderStats render_tiles(const Scene& scene, const CameraDesc& camera, const RenderSettings& settings, Film film,
                         int tile_begin, int tile_end) {
    const int tiles_x = (camera.width + kTileSize - 1) / kTileSize;
    std::atomic<uint64_t> rays{0}, composited{0}, traversals{0};
    const int threads = settings.threads > 0 ? settings.threads : tbb::this_task_arena::max_concurrency();
    tbb::task_arena arena(threads);
    arena.execute([&] {
        tbb::parallel_for(tbb::blocked_range<int>(tile_begin, tile_end, 1), [&](const tbb::blocked_range<int>& range) {
            RenderStats local;
            for (int tile = range.begin(); tile != range.end(); ++tile) {
                const int x0 = (tile % tiles_x) * kTileSize, y0 = (tile / tiles_x) * kTileSize;
                const int x1 = std::min(x0 + kTileSize, camera.width), y1 = std::min(y0 + kTileSize, camera.height);
                Horizon horizon;  // handed from each packet to the next, its neighbour
                for (int y = y0; y < y1; y += kPacketHeight)
                    for (int x = x0; x < x1; x += kPacketWidth)
                        render_block(scene, camera, settings, x, std::min(x + kPacketWidth, x1), y,
                                     std::min(y + kPacketHeight, y1), film, local, horizon);
            }
            rays += local.rays;
            composited += local.composited;
            traversals += local.traversals;
        });
    });
    return RenderStats{rays.load(), composited.load(), traversals.load()};
}

}  // namespace splatray
