// Front-to-back compositing of Gaussian hits along one ray, shared by every particle method.
#pragma once

#include "math/sh.h"
#include "render/colour.h"
#include "render/settings.h"
#include "scene/scene.h"

namespace splatray {

// What the Gaussians in front of the first surface contribute to a ray.
struct GaussianSegment {
    Vec3 radiance;       // the composite of the colours as the clouds store them (what training differentiates)
    SplitRadiance light;  // the same, split by colour space: light.scene_linear() is what light transport carries
    float transmittance = 1;
    float depth_sum = 0;  // sum of weight * t, weight = T * alpha
    uint32_t composited = 0;
    uint32_t traversals = 0;
    SurfaceHit surface;
};

// The colour of a Gaussian seen along a ray: its SH evaluated with the view direction of sh_view, which lives in
// the cloud's object space. Shared by every method that colours Gaussians.
class GaussianShading {
public:
    GaussianShading(const Scene& scene, const Ray& ray, const RenderSettings& settings)
        : scene_(scene), ray_(ray), settings_(settings) {}

    GaussianColor shade(uint32_t instance_id, uint32_t index) {
        const Instance& instance = scene_.instance(instance_id);
        const GaussianSet& cloud = scene_.cloud(instance.prototype);
        GaussianColor c;
        c.lighting = instance.light_factors.empty() ? 1.0f : instance.light_factors[index];
        c.display_referred = cloud.display_referred();
        if (settings_.sh_view == ShView::center) {
            c.unlit = sh_color(cloud.sh_degree(), cloud.sh(index),
                               normalize(cloud.particle(index).mean - instance.world_to_object.point(ray_.origin)));
            return c;
        }
        // The ray's direction in the instance's object space: its SH basis once per ray and instance.
        if (instance_id != cached_instance_) {
            cached_instance_ = instance_id;
            sh_basis(cloud.sh_degree(), normalize(instance.world_to_object.vector(ray_.direction)), cached_basis_);
        }
        c.unlit = sh_color_from_basis(cloud.sh_degree(), cloud.sh(index), cached_basis_);
        return c;
    }
    Vec3 color(uint32_t instance_id, uint32_t index) { return shade(instance_id, index).lit(); }

private:
    const Scene& scene_;
    const Ray& ray_;
    const RenderSettings& settings_;
    uint32_t cached_instance_ = kInvalidId;
    float cached_basis_[16];
};

class Compositor {
public:
    Compositor(const Scene& scene, const Ray& ray, const RenderSettings& settings)
        : shading_(scene, ray, settings), settings_(settings) {}

    // Composites one hit (given in order). Returns false once the ray is saturated.
    bool add(const GaussianHit& hit) {
        const float weight = segment.transmittance * hit.alpha;
        const GaussianColor color = shading_.shade(hit.instance, hit.index);
        segment.radiance += color.lit() * weight;
        segment.light.add(color, weight);
        segment.depth_sum += weight * hit.t;
        segment.transmittance *= 1 - hit.alpha;
        ++segment.composited;
        return segment.transmittance >= settings_.transmittance_min;
    }

    GaussianSegment segment;

private:
    GaussianShading shading_;
    const RenderSettings& settings_;
};

}  // namespace splatray
