// The named outputs of a render (Mitsuba's AOVs): one table of names, channels and types; the film, the
// bindings, splatray.Image and Blender's passes all derive from it. A caller asks for the outputs it needs and
// only those are accumulated and written.
#pragma once

#include <cstddef>
#include <cstdint>

namespace splatray {

// How a pixel's samples combine: their mean; their sum (an int32 count); or a weighted mean (the sample gives
// value * weight and weight; a pixel of zero weight is +inf, as an empty pixel's depth).
enum class Reduction { mean, sum, weighted_mean };

// X(name, channels, reduction, description); int32 outputs are the sums, the others float32.
#define SPLATRAY_OUTPUTS(X)                                                                                      \
    X(rgba, 4, mean, "linear premultiplied RGBA over transparent black")                                          \
    X(depth, 1, weighted_mean, "alpha-weighted distance along the camera ray, inf where empty")                   \
    X(median_depth, 1, weighted_mean, "distance where the camera ray's transmittance crosses 0.5 (the Gaussians "   \
                                      "in front of the first surface, else that surface), inf where it never does")  \
    X(hits, 1, sum, "Gaussians composited on the camera rays, summed over samples")                               \
    X(normal, 3, mean, "shading normal of the first surface (0 where none)")                                      \
    X(denoising_albedo, 3, mean, "the denoiser's albedo guide: colour of the first visible matter, Gaussians and "  \
                                 "rough surfaces, seen past mirror-like ones")                                    \
    X(denoising_normal, 3, mean, "the denoiser's normal guide: shading normal of the first rough surface, seen "   \
                                 "past mirror-like ones (0 where none)")                                          \
    X(samples, 1, sum, "samples taken (adaptive sampling stops some pixels early)")                               \
    X(gaussian_alpha, 1, mean, "the Gaussians' alpha in front of the first surface (a matte of the splats)")      \
    X(surface_coverage, 1, mean, "the share of camera rays that reach an opaque surface (a matte of the meshes)")

enum class Output : int {
#define SPLATRAY_OUTPUT_ENUM(name, channels, reduction, description) name,
    SPLATRAY_OUTPUTS(SPLATRAY_OUTPUT_ENUM)
#undef SPLATRAY_OUTPUT_ENUM
};

struct OutputInfo {
    const char* name;
    int channels;
    Reduction reduction;
    const char* description;
};

constexpr OutputInfo kOutputs[] = {
#define SPLATRAY_OUTPUT_INFO(name, channels, reduction, description) {#name, channels, Reduction::reduction, description},
    SPLATRAY_OUTPUTS(SPLATRAY_OUTPUT_INFO)
#undef SPLATRAY_OUTPUT_INFO
};
constexpr int kOutputCount = int(sizeof(kOutputs) / sizeof(kOutputs[0]));
constexpr int kMaxOutputChannels = 4;

constexpr const OutputInfo& info(Output output) { return kOutputs[int(output)]; }

// Caller-owned output buffers, row-major from the top-left pixel, each (h, w, channels) of float32, or int32
// for a sum; a null buffer is an output not asked for.
struct Film {
    void* buffers[kOutputCount] = {};

    bool wants(Output output) const { return buffers[int(output)] != nullptr; }
};

}  // namespace splatray
