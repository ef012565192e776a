// Light transport from a camera ray's first Gaussian segment on: surfaces, lights, world, bounces.
#pragma once

#include <cmath>
#include <limits>

#include "render/compositor.h"
#include "render/outputs.h"
#include "render/sampler.h"
#include "render/settings.h"

namespace splatray {

// One sample of a pixel: what every output of the film (outputs.h) reads.
struct PathSample {
    Vec3 radiance;
    float alpha = 0;
    float gaussian_alpha = 0;    // the Gaussians' alpha in front of the first surface (a matte of the splats)
    float surface_coverage = 0;  // 1 where the camera ray reaches an opaque surface (a matte of the meshes)
    float depth_sum = 0, depth_weight = 0;  // weighted distance along the camera ray
    float median_depth = std::numeric_limits<float>::infinity();  // where the transmittance crosses 0.5
    Vec3 normal;                            // of the first surface
    Vec3 denoising_albedo, denoising_normal;  // the denoiser's guides (outputs.h)
    uint32_t composited = 0, traversals = 0;

    // This sample's value of `output`: its channels, then a weighted mean's weight (outputs.h).
    void values(Output output, float* v) const {
        switch (output) {
            case Output::rgba: v[0] = radiance.x, v[1] = radiance.y, v[2] = radiance.z, v[3] = alpha; return;
            case Output::depth: v[0] = depth_sum, v[1] = depth_weight; return;
            case Output::median_depth: {
                const bool crossed = std::isfinite(median_depth);  // a sample that never crosses has no weight
                v[0] = crossed ? median_depth : 0, v[1] = crossed ? 1 : 0;
                return;
            }
            case Output::hits: v[0] = float(composited); return;
            case Output::normal: v[0] = normal.x, v[1] = normal.y, v[2] = normal.z; return;
            case Output::denoising_albedo:
                v[0] = denoising_albedo.x, v[1] = denoising_albedo.y, v[2] = denoising_albedo.z;
                return;
            case Output::denoising_normal:
                v[0] = denoising_normal.x, v[1] = denoising_normal.y, v[2] = denoising_normal.z;
                return;
            case Output::samples: v[0] = 1; return;
            case Output::gaussian_alpha: v[0] = gaussian_alpha; return;
            case Output::surface_coverage: v[0] = surface_coverage; return;
        }
    }
};

// `first` is what the camera ray met in front of its first surface (traced by the caller, in packets).
PathSample trace_path(const Scene& scene, const Ray& camera_ray, const GaussianSegment& first,
                      const RenderSettings& settings, Sampler& sampler);

}  // namespace splatray
