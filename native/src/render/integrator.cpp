#include "render/integrator.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <utility>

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

// A pixel's sums of the outputs the film asks for, and its luminance moments for adaptive sampling. Each output's
// code is a template instance, unrolled over the table, so that its channels and reduction are constants: a loop
// over the table, branching on them per output and sample, cost 2% of a seal render.
class PixelSum {
public:
    bool done = false;

    void add(const PathSample& s, const Film& film) {
        add_each(s, film, std::make_index_sequence<kOutputCount>());
        const double y = 0.2126 * s.radiance.x + 0.7152 * s.radiance.y + 0.0722 * s.radiance.z;
        luminance_ += y;
        luminance_squared_ += y * y;
        ++samples_;
    }
    uint32_t samples() const { return samples_; }
    // The standard error of the mean luminance, relative to it (with a floor so that black pixels converge).
    bool converged(float threshold) const {
        const double n = samples_, mean = luminance_ / n, variance = std::max(0.0, luminance_squared_ / n - mean * mean);
        return std::sqrt(variance / n) <= threshold * std::max(mean, 1e-2);
    }
    void write(const Film& film, size_t pixel) const {
        write_each(film, pixel, std::make_index_sequence<kOutputCount>());
    }

private:
    template <size_t... O>
    void add_each(const PathSample& s, const Film& film, std::index_sequence<O...>) {
        (add_output<Output(O)>(s, film), ...);
    }
    template <size_t... O>
    void write_each(const Film& film, size_t pixel, std::index_sequence<O...>) const {
        (write_output<Output(O)>(film, pixel), ...);
    }

    template <Output O>
    void add_output(const PathSample& s, const Film& film) {
        if (!film.wants(O)) return;
        constexpr OutputInfo output = info(O);
        float v[kMaxOutputChannels + 1];
        s.values(O, v);
        if constexpr (output.reduction == Reduction::sum) {
            counts_[int(O)] += uint32_t(v[0]);
        } else {
            constexpr int n = output.channels + (output.reduction == Reduction::weighted_mean ? 1 : 0);
            for (int c = 0; c < n; ++c) sums_[int(O)][c] += v[c];
        }
    }

    template <Output O>
    void write_output(const Film& film, size_t pixel) const {
        if (!film.wants(O)) return;
        constexpr OutputInfo output = info(O);
        if constexpr (output.reduction == Reduction::sum) {
            static_cast<int32_t*>(film.buffers[int(O)])[pixel] = int32_t(counts_[int(O)]);
        } else {
            float* out = static_cast<float*>(film.buffers[int(O)]) + size_t(output.channels) * pixel;
            const float* sums = sums_[int(O)];
            const float inv = 1.0f / float(std::max(samples_, 1u)), weight = sums[output.channels];
            for (int c = 0; c < output.channels; ++c)
                out[c] = output.reduction == Reduction::mean ? sums[c] * inv
                         : weight > 0                        ? sums[c] / weight
                                                             : std::numeric_limits<float>::infinity();
        }
    }

    float sums_[kOutputCount][kMaxOutputChannels + 1] = {};
    uint32_t counts_[kOutputCount] = {};
    double luminance_ = 0, luminance_squared_ = 0;
    uint32_t samples_ = 0;
};

// Pixel blocks whose rays are traced together, one packet per sample.
constexpr int kPacketWidth = 4, kPacketHeight = 2;
static_assert(kPacketWidth * kPacketHeight == kPacketSize, "a pixel block fills one packet");
constexpr int kAdaptiveCheckInterval = 8;

// Renders the pixels [x0,x1) x [y0,y1) of one block.
void render_block(const Scene& scene, const CameraDesc& camera, const RenderSettings& settings, int x0, int x1,
                  int y0, int y1, const Film& film, RenderStats& stats, Horizon& horizon) {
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
            sum.add(sample, film);
            stats.composited += sample.composited;
            stats.traversals += sample.traversals;
            ++stats.rays;
            if (settings.adaptive_threshold > 0 && int(sum.samples()) >= settings.adaptive_min_samples &&
                sum.samples() % kAdaptiveCheckInterval == 0)
                sum.done = sum.converged(settings.adaptive_threshold);
        }
    }
    for (int i = 0; i < count; ++i) sums[i].write(film, size_t(py[i]) * camera.width + px[i]);
}

}  // namespace

RenderStats render_tiles(const Scene& scene, const CameraDesc& camera, const RenderSettings& settings, Film film,
                         int tile_begin, int tile_end, RenderControl* control) {
    const int tiles_x = (camera.width + kTileSize - 1) / kTileSize;
    const auto tile_box = [&](int tile, int& x0, int& x1, int& y0, int& y1) {
        x0 = (tile % tiles_x) * kTileSize, y0 = (tile / tiles_x) * kTileSize;
        x1 = std::min(x0 + kTileSize, camera.width), y1 = std::min(y0 + kTileSize, camera.height);
    };
    if (control) {
        uint64_t pixels = 0;
        for (int tile = tile_begin, x0, x1, y0, y1; tile < tile_end; ++tile) {
            tile_box(tile, x0, x1, y0, y1);
            pixels += uint64_t(x1 - x0) * uint64_t(y1 - y0);
        }
        control->pixels_total = pixels;
    }
    std::atomic<uint64_t> rays{0}, composited{0}, traversals{0};
    const int threads = settings.threads > 0 ? settings.threads : tbb::this_task_arena::max_concurrency();
    tbb::task_arena arena(threads);
    arena.execute([&] {
        tbb::parallel_for(tbb::blocked_range<int>(tile_begin, tile_end, 1), [&](const tbb::blocked_range<int>& range) {
            RenderStats local;
            const CancelScope cancel_scope(control ? &control->cancelled : nullptr);
            for (int tile = range.begin(); tile != range.end(); ++tile) {
                int x0, x1, y0, y1;
                tile_box(tile, x0, x1, y0, y1);
                Horizon horizon;  // handed from each packet to the next, its neighbour
                for (int y = y0; y < y1; y += kPacketHeight)
                    for (int x = x0; x < x1; x += kPacketWidth) {
                        if (control && control->cancelled.load(std::memory_order_relaxed)) break;
                        const int bx1 = std::min(x + kPacketWidth, x1), by1 = std::min(y + kPacketHeight, y1);
                        render_block(scene, camera, settings, x, bx1, y, by1, film, local, horizon);
                        if (control) control->pixels_done += uint64_t(bx1 - x) * uint64_t(by1 - y);
                    }
            }
            rays += local.rays;
            composited += local.composited;
            traversals += local.traversals;
        });
    });
    return RenderStats{rays.load(), composited.load(), traversals.load()};
}

}  // namespace splatray
