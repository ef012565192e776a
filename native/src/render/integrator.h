// Renders image tiles: camera rays, samples per pixel, the film, threads.
#pragma once

#include <atomic>
#include <cstdint>

#include "render/camera.h"
#include "render/outputs.h"
#include "render/settings.h"
#include "scene/scene.h"

namespace splatray {

constexpr int kTileSize = 16;

struct RenderStats {
    uint64_t rays = 0;
    uint64_t composited = 0;
    uint64_t traversals = 0;
};

inline int tile_count(const CameraDesc& camera) {
    return ((camera.width + kTileSize - 1) / kTileSize) * ((camera.height + kTileSize - 1) / kTileSize);
}

// Shared with the caller while tiles render (from another thread): the cancel it asks for, which the render sees
// before each block of 8 pixels, and the pixels done so far.
struct RenderControl {
    std::atomic<bool> cancelled{false};
    std::atomic<uint64_t> pixels_done{0}, pixels_total{0};

    float progress() const {
        const uint64_t total = pixels_total.load();
        return total ? float(double(pixels_done.load()) / double(total)) : 0.0f;
    }
};

// Renders tiles [tile_begin, tile_end) (row-major tile order) into the outputs the film asks for. The scene
// must be prepared.
RenderStats render_tiles(const Scene& scene, const CameraDesc& camera, const RenderSettings& settings, Film film,
                         int tile_begin, int tile_end, RenderControl* control = nullptr);

}  // namespace splatray
