#pragma once

#include <cstdint>
#include <limits>

namespace splatray {

// The enums' members, each declared once: the bindings name them from these lists (SPLATRAY_BIND_ENUM).
#define SPLATRAY_METHODS(X) X(kbuffer) X(exact) X(stochastic) X(volume)
#define SPLATRAY_SH_VIEWS(X) X(ray) X(center)
#define SPLATRAY_ENUM_MEMBER(name) name,
enum class Method { SPLATRAY_METHODS(SPLATRAY_ENUM_MEMBER) };
enum class ShView { SPLATRAY_SH_VIEWS(SPLATRAY_ENUM_MEMBER) };

constexpr double kUnbounded = std::numeric_limits<double>::infinity();

// Every render setting, declared once: X(type, name, default, minimum, maximum, label, description), the range
// inclusive (ignored for the enums). The struct, validate(), the Python bindings and through them
// splatray.RenderSettings, the CLI and the Blender properties all derive from this table.
// The volume method's step at distance t (metres) with transmittance T is min(max(t / volume_beta,
// volume_step_min) * T^(-1/3), volume_step_max) (RayGaussX), or volume_step_min everywhere without
// volume_adaptive_step (docs/rendering_model.md).
#define SPLATRAY_RENDER_SETTINGS(X)                                                                                   \
    X(Method, method, Method::kbuffer, 0, 0, "Method", "How the Gaussians along a ray are composited")                \
    X(int, k, 256, 1, 4096, "Hits per Traversal", "How many hits a k-buffer traversal collects")                      \
    X(float, alpha_min, 1.0f / 255.0f, 1e-12, 1, "Minimum Alpha", "Hits fainter than this are skipped")              \
    X(float, alpha_max, 0.99f, 1e-12, 1, "Maximum Alpha", "A Gaussian's alpha is clamped to this")                    \
    X(float, transmittance_min, 1e-4f, 0, 0.999, "Minimum Transmittance",                                            \
      "A ray stops when less than this much light gets through")                                                      \
    X(float, bound_scale, 1.0f, 0.01, 4, "Bound Scale",                                                               \
      "Scales the bounding ellipsoid of every Gaussian (below 1 trades accuracy for speed)")                          \
    X(ShView, sh_view, ShView::ray, 0, 0, "SH Direction", "The direction the view-dependent colour is evaluated along") \
    X(int, spp, 1, 1, 65536, "Samples", "Samples per pixel")                                                          \
    X(uint32_t, seed, 0, 0, 4294967295.0, "Seed", "Seed of the sampler")                                             \
    X(int, threads, 0, 0, kUnbounded, "Threads", "Render threads (0: all cores)")                                     \
    /* Light transport, with Cycles' bounce limits and defaults. */                                                   \
    X(int, max_bounces, 12, 0, 1024, "Total", "Most bounces of any kind on a path")                                   \
    X(int, diffuse_bounces, 4, 0, 1024, "Diffuse", "Most diffuse bounces")                                            \
    X(int, glossy_bounces, 4, 0, 1024, "Glossy", "Most glossy (reflection) bounces")                                  \
    X(int, transmission_bounces, 12, 0, 1024, "Transmission", "Most transmission (refraction) bounces")               \
    X(int, transparent_bounces, 8, 0, 1024, "Transparent",                                                            \
      "Most surfaces a path passes through where a material's alpha lets it")                                         \
    X(int, russian_roulette_after, 3, 0, 1024, "Russian Roulette After",                                              \
      "Bounces after which a path may end at random, weighted by its throughput")                                     \
    /* Cycles' remedies for fireflies, with its defaults (docs/rendering_model.md, Fireflies). */                     \
    X(float, sample_clamp_direct, 0.0f, 0, kUnbounded, "Clamp Direct",                                                \
      "A sample's light at the first surface is scaled down to this sum of RGB (0: off)")                             \
    X(float, sample_clamp_indirect, 10.0f, 0, kUnbounded, "Clamp Indirect",                                           \
      "A sample's light gathered after a bounce is scaled down to this sum of RGB (0: off)")                          \
    X(float, blur_glossy, 1.0f, 0, 10, "Filter Glossy",                                                               \
      "Roughens glossy lobes met after a blurry bounce, trading a little bias for far less noise")                    \
    X(bool, caustics_reflective, true, 0, 1, "Reflective Caustics", "Glossy reflection after a diffuse bounce")       \
    X(bool, caustics_refractive, true, 0, 1, "Refractive Caustics", "Refraction after a diffuse bounce")              \
    X(bool, transparent_background, true, 0, 1, "Transparent Background",                                             \
      "Blender's film transparent: the world lights the scene, the camera sees alpha 0 where it sees the world")      \
    X(float, adaptive_threshold, 0.0f, 0, 1, "Threshold",                                                             \
      "Relative noise (standard error of the mean luminance) at which a pixel stops sampling; 0: never stops early")  \
    X(int, adaptive_min_samples, 16, 1, 65536, "Min Samples", "Samples a pixel takes before it may stop")            \
    /* The volume method. */                                                                                          \
    X(float, density_scale, 1.0f, 0, kUnbounded, "Density Scale", "Scales every Gaussian's density")                  \
    X(float, volume_step_min, 0.002f, 1e-6, kUnbounded, "Step Min", "Smallest ray-marching step (metres)")            \
    X(float, volume_step_max, 0.2f, 1e-6, kUnbounded, "Step Max", "Largest ray-marching step (metres)")               \
    X(float, volume_beta, 500.0f, 1e-6, kUnbounded, "Step Distance Ratio", "The step grows as distance / this")       \
    X(int, volume_slab_steps, 8, 1, 1024, "Steps per Slab", "Steps between two gathers of Gaussians")                 \
    X(bool, volume_adaptive_step, true, 0, 1, "Adaptive Step", "Grow the step with distance and transmittance")       \
    X(bool, volume_skip_empty, true, 0, 1, "Skip Empty Space",                                                        \
      "Jump over slabs where no Gaussian lies (with a closest-entry query where nothing gathered lies ahead)")

struct RenderSettings {
#define SPLATRAY_SETTING_FIELD(type, name, default_value, minimum, maximum, label, description) \
    type name = default_value;
    SPLATRAY_RENDER_SETTINGS(SPLATRAY_SETTING_FIELD)
#undef SPLATRAY_SETTING_FIELD
};

// Throws std::invalid_argument naming the first setting outside its range (NaN included), or a pair out of order.
void validate(const RenderSettings& settings);

}  // namespace splatray
