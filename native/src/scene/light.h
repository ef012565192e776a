// Lights in Blender's units, and the world (constant colour or equirectangular image, importance-sampled).
#pragma once

#include <vector>

#include "math/vec.h"
#include "scene/material.h"

namespace splatray {

// Each enum's members once, as render/settings.h's: the bindings name them from these lists.
#define SPLATRAY_LIGHT_KINDS(X) X(point) X(spot) X(sun) X(area)
#define SPLATRAY_AREA_SHAPES(X) X(square) X(rectangle) X(disk) X(ellipse)
#define SPLATRAY_LIGHT_ENUM_MEMBER(name) name,
enum class LightKind { SPLATRAY_LIGHT_KINDS(SPLATRAY_LIGHT_ENUM_MEMBER) };
enum class AreaShape { SPLATRAY_AREA_SHAPES(SPLATRAY_LIGHT_ENUM_MEMBER) };
#undef SPLATRAY_LIGHT_ENUM_MEMBER

struct Light {
    LightKind kind = LightKind::point;
    Vec3 color{1, 1, 1};
    float power = 10;           // W (point, spot, area); W/m^2 (sun: its "strength")
    Vec3 position;              // point, spot, area centre
    Vec3 direction{0, 0, -1};   // spot axis, sun direction of travel, area normal (emits along it)
    float radius = 0;           // point, spot: sphere radius
    float spot_size = 0.785f;   // spot: full cone angle (radians)
    float spot_blend = 0.15f;
    float angle = 0;            // sun: angular diameter (radians)
    AreaShape shape = AreaShape::square;
    Vec3 axis_u{1, 0, 0}, axis_v{0, 1, 0};  // area: unit axes of the emitter's plane
    float size_u = 1, size_v = 1;             // area: extents along them (diameters for disk and ellipse)
};

// Incident light at a point from a sampled point on a light.
struct LightSample {
    Vec3 direction;     // unit, from the shading point towards the light
    float distance;     // to the sampled point (inf for the sun and the world)
    Vec3 radiance;      // arriving radiance divided by the pdf (solid angle), i.e. the estimator's weight
    float pdf;          // solid-angle pdf of the sample, 0 for delta lights
    bool delta;         // BSDF sampling can never hit it (points and suns of no size)
};

class World {
public:
    World() = default;
    explicit World(Vec3 color) : color_(color) {}
    World(Texture image, float strength);

    bool is_black() const { return image_.width == 0 && color_.x <= 0 && color_.y <= 0 && color_.z <= 0; }
    Vec3 radiance(Vec3 direction) const;
    // Samples a direction by the image's brightness (uniform sphere for a constant colour).
    Vec3 sample(float u1, float u2, float& pdf) const;
    float pdf(Vec3 direction) const;

private:
    Vec3 color_{0, 0, 0};
    Texture image_;
    float strength_ = 1;
    std::vector<float> row_cdf_;     // (height + 1)
    std::vector<float> column_cdf_;  // (height, width + 1)
    float total_weight_ = 0;
};

// Samples light `light` as seen from point `p`.
LightSample sample_light(const Light& light, Vec3 p, float u1, float u2);
// Radiance a ray leaving `origin` along `direction` receives from a light of some size it meets before `tmax`
// (an area, a sphere, a sun's disk: the sun only on a ray that meets nothing, tmax infinite), with its pdf as
// sample_light would have produced it (for multiple importance sampling); false when it misses.
bool hit_light(const Light& light, Vec3 origin, Vec3 direction, float tmax, Vec3& radiance, float& pdf);

}  // namespace splatray
