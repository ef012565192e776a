// Front-to-back compositing of Gaussian hits along one ray, shared by every particle method.
#pragma once

#include <limits>

#include "math/sh.h"
#include "render/colour.h"
#include "render/settings.h"
#include "scene/scene.h"

namespace splatray {

// What the Gaussians in front of the first surface contribute to a ray.
struct GaussianSegment {
    SplitRadiance light;  // the composite split by colour space: light.scene_linear() is what light transport carries
    Vec3 radiance;        // the composite of the colours as the clouds store them, where asked for (training's)
    float transmittance = 1;
    float depth_sum = 0;  // sum of weight * t, weight = T * alpha
    float median_t = std::numeric_limits<float>::infinity();  // where the transmittance crosses 0.5
    uint32_t composited = 0;
    uint32_t traversals = 0;
    SurfaceHit surface;
};

// The colour of a Gaussian seen along a ray: its SH evaluated with the view direction of sh_view, which lives in
// the cloud's object space. Shared by every method that colours Gaussians. What depends on the instance alone (its
// cloud, light factors, the ray in its object space and the SH basis there) is found once per instance met: a ray's
// hits mostly come from one.
class GaussianShading {
public:
    GaussianShading(const Scene& scene, const Ray& ray, const RenderSettings& settings)
        : scene_(scene), ray_(ray), settings_(settings) {}

    GaussianColor shade(uint32_t instance_id, uint32_t index) {
        if (instance_id != instance_id_) enter(instance_id);
        GaussianColor c;
        c.lighting = light_factors_ ? light_factors_[index] : 1.0f;
        c.display_referred = cloud_->display_referred();
        const int degree = cloud_->sh_degree();
        c.unlit = settings_.sh_view == ShView::center
                      ? sh_color(degree, cloud_->sh(index), normalize(cloud_->particle(index).mean - origin_))
                      : sh_color_from_basis(degree, cloud_->sh(index), basis_);
        return c;
    }

private:
    void enter(uint32_t instance_id) {
        const Instance& instance = scene_.instance(instance_id);
        instance_id_ = instance_id;
        cloud_ = &scene_.cloud(instance.prototype);
        light_factors_ = instance.light_factors.empty() ? nullptr : instance.light_factors.data();
        if (settings_.sh_view == ShView::center)
            origin_ = instance.world_to_object.point(ray_.origin);
        else
            sh_basis(cloud_->sh_degree(), normalize(instance.world_to_object.vector(ray_.direction)), basis_);
    }

    const Scene& scene_;
    const Ray& ray_;
    const RenderSettings& settings_;
    uint32_t instance_id_ = kInvalidId;
    const GaussianSet* cloud_ = nullptr;
    const float* light_factors_ = nullptr;
    Vec3 origin_;      // sh_view center: the ray's origin in the instance's object space
    float basis_[16];  // otherwise: the SH basis of the ray's direction there
};

class Compositor {
public:
    // The backward pass differentiates segment.radiance, which only it reads: the forward render leaves it out
    // (its sums per hit cost 1% of a seal render).
    enum class Radiance { split, split_and_stored };

    Compositor(const Scene& scene, const Ray& ray, const RenderSettings& settings, Radiance kept = Radiance::split)
        : shading_(scene, ray, settings), settings_(settings), stored_(kept == Radiance::split_and_stored) {}

    // Composites one hit (given in order). Returns false once the ray is saturated.
    bool add(const GaussianHit& hit) {
        const float weight = segment.transmittance * hit.alpha;
        const GaussianColor color = shading_.shade(hit.instance, hit.index);
        if (stored_) segment.radiance += color.lit() * weight;
        segment.light.add(color, weight);
        segment.depth_sum += weight * hit.t;
        if (segment.transmittance >= 0.5f && segment.transmittance - weight < 0.5f) segment.median_t = hit.t;
        segment.transmittance *= 1 - hit.alpha;
        ++segment.composited;
        return segment.transmittance >= settings_.transmittance_min;
    }

    GaussianSegment segment;

private:
    GaussianShading shading_;
    const RenderSettings& settings_;
    bool stored_;
};

}  // namespace splatray
