#pragma once

#include <cstdint>

namespace splatray {

enum class Method { kbuffer, exact, stochastic, volume };
enum class ShView { ray, center };

struct RenderSettings {
    Method method = Method::kbuffer;
    int k = 256;
    float alpha_min = 1.0f / 255.0f;
    float alpha_max = 0.99f;
    float transmittance_min = 1e-4f;
    float bound_scale = 1.0f;
    ShView sh_view = ShView::ray;
    int spp = 1;
    uint32_t seed = 0;
    int threads = 0;  // 0: all cores
    // Light transport, with Cycles' bounce limits and defaults.
    int max_bounces = 12;
    int diffuse_bounces = 4;
    int glossy_bounces = 4;
    int transmission_bounces = 12;
    int transparent_bounces = 8;
    int russian_roulette_after = 3;
    // Cycles' remedies for fireflies, with its defaults: a sample's light gathered after a bounce (indirect) or at
    // the first surface (direct) is scaled down to this sum of RGB (0: off); glossy lobes met after a blurry bounce
    // are roughened by blur_glossy (Filter Glossy); after a diffuse bounce, glossy reflection and refraction may
    // be left out (caustics_reflective, caustics_refractive).
    float sample_clamp_direct = 0;
    float sample_clamp_indirect = 10;
    float blur_glossy = 1;
    bool caustics_reflective = true;
    bool caustics_refractive = true;
    bool transparent_background = true;  // Blender's film transparent: the world lights the scene, alpha stays 0
    float adaptive_threshold = 0;        // > 0: stop a pixel once its noise (relative standard error) is under it
    int adaptive_min_samples = 16;
    // The volume method (docs/rendering_model.md): density = density_scale * the Gaussians' peak densities; the
    // step at distance t (metres) with transmittance T is min(max(t / volume_beta, volume_step_min) * T^(-1/3),
    // volume_step_max) (RayGaussX), or volume_step_min everywhere without volume_adaptive_step; each slab spans
    // volume_slab_steps steps (the first one reaches the tile's horizon, later ones grow, with skipping on);
    // volume_skip_empty jumps over empty space (with a closest-entry query where nothing gathered lies ahead).
    float density_scale = 1.0f;
    float volume_step_min = 0.002f;
    float volume_step_max = 0.2f;
    float volume_beta = 500.0f;
    int volume_slab_steps = 8;
    bool volume_adaptive_step = true;
    bool volume_skip_empty = true;
};

}  // namespace splatray
