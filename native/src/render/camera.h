// Camera ray generation; the definition is Camera.pixel_rays in splatray/camera.py (plus the thin lens).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <stdexcept>
#include <string>

#include "math/vec.h"
#include "scene/bvh.h"

namespace splatray {

struct CameraDesc {
    Affine camera_to_world;  // camera looks down -Z, +Y up
    int width = 1, height = 1;
    bool orthographic = false;
    float half_x = 1, half_y = 1;    // image plane half extents (at distance 1, or metres when orthographic)
    float offset_x = 0, offset_y = 0;  // lens shift on that plane
    float aperture_radius = 0, focus_distance = 1;
    float clip_start = 0, clip_end = INFINITY;
    // A camera of given rays (Camera.from_rays), when set: pixel (x, y) traces rays[y * width + x], eight floats
    // each (origin, unit direction, tnear, tfar), and the fields above are unused.
    const float* rays = nullptr;

    // A world-space ray with unit direction through image position (x, y) in pixels from the top-left corner;
    // (lens_u, lens_v) in [0,1)^2 picks the point on the lens.
    Ray generate(float x, float y, float lens_u, float lens_v) const {
        if (rays) return given_ray(x, y);
        const float px = (2 * x / width - 1) * half_x + offset_x;
        const float py = (1 - 2 * y / height) * half_y + offset_y;
        Vec3 origin, direction;
        if (orthographic) {
            origin = Vec3(px, py, 0);
            direction = Vec3(0, 0, -1);
        } else {
            direction = normalize(Vec3(px, py, -1));
            if (aperture_radius > 0) {
                // Uniform by area on the lens disk.
                const float r = aperture_radius * std::sqrt(lens_u), phi = 6.28318530718f * lens_v;
                origin = Vec3(r * std::cos(phi), r * std::sin(phi), 0);
                const Vec3 focus = Vec3(px, py, -1) * focus_distance;
                direction = normalize(focus - origin);
            }
        }
        // Clipping is along the view axis, as in Blender.
        const float axial = -direction.z;
        Ray ray;
        ray.origin = camera_to_world.point(origin);
        const Vec3 world_direction = camera_to_world.vector(direction);
        const float scale = 1 / length(world_direction);
        ray.direction = world_direction * scale;
        ray.tnear = ray.start = clip_start / axial / scale;
        ray.tfar = clip_end / axial / scale;
        return ray;
    }

    Ray given_ray(float x, float y) const {
        const int column = std::min(std::max(int(x), 0), width - 1), row = std::min(std::max(int(y), 0), height - 1);
        const float* r = rays + 8 * (size_t(row) * size_t(width) + size_t(column));
        Ray ray;
        ray.origin = Vec3(r[0], r[1], r[2]);
        ray.direction = Vec3(r[3], r[4], r[5]);
        ray.tnear = ray.start = r[6];
        ray.tfar = r[7];
        return ray;
    }
};

// Throws std::invalid_argument for a camera out of range, or whose rays Embree cannot take (it would abort the
// process): a singular or non-finite matrix, or ray origins beyond +-kMaxCoordinate.
inline void validate(const CameraDesc& c) {
    const auto fail = [](const std::string& problem) { throw std::invalid_argument("camera: " + problem); };
    if (c.width < 1 || c.height < 1) fail("the resolution must be at least 1x1");
    const Mat3& m = c.camera_to_world.linear;
    for (int r = 0; r < 3; ++r)
        for (int col = 0; col < 3; ++col)
            if (!(std::fabs(m.m[r][col]) <= kMaxCoordinate)) fail("the matrix must be finite and within +-1e18");
    const float det = dot(m.column(0), cross(m.column(1), m.column(2)));
    if (!(std::fabs(det) > 0 && std::isfinite(det))) fail("the matrix is singular");
    if (!(c.half_x > 0 && c.half_y > 0 && std::isfinite(c.half_x) && std::isfinite(c.half_y) &&
          std::isfinite(c.offset_x) && std::isfinite(c.offset_y)))
        fail("the image plane must be finite");
    if (!(c.aperture_radius >= 0 && std::isfinite(c.aperture_radius) && c.focus_distance > 0 &&
          std::isfinite(c.focus_distance)))
        fail("depth of field needs a finite aperture_radius >= 0 and focus_distance > 0");
    if (!(c.clip_start >= 0 && std::isfinite(c.clip_start) && c.clip_end > c.clip_start))
        fail("the clip range must be finite at its start and not empty");
    // Every ray starts within `spread` of the camera's position along each camera axis.
    const float spread_x = c.orthographic ? std::fabs(c.half_x) + std::fabs(c.offset_x) : c.aperture_radius;
    const float spread_y = c.orthographic ? std::fabs(c.half_y) + std::fabs(c.offset_y) : c.aperture_radius;
    for (int r = 0; r < 3; ++r) {
        const float reach = std::fabs(c.camera_to_world.translation[r]) + std::fabs(m.m[r][0]) * spread_x +
                            std::fabs(m.m[r][1]) * spread_y;
        if (!(reach <= kMaxCoordinate))
            fail("its rays start beyond +-1e18 from the origin (at " + std::to_string(reach) +
                 "), where the ray tracer cannot go");
    }
    const size_t count = c.rays ? size_t(c.width) * size_t(c.height) : 0;
    for (size_t i = 0; i < count; ++i) {
        const float* r = c.rays + 8 * i;
        const float norm = std::sqrt(r[3] * r[3] + r[4] * r[4] + r[5] * r[5]);
        bool within = std::fabs(norm - 1) < 1e-3f && r[6] >= 0 && std::isfinite(r[6]) && r[7] >= r[6];
        for (int k = 0; k < 3; ++k) within = within && std::fabs(r[k]) <= kMaxCoordinate;
        if (!within)
            fail("ray " + std::to_string(i) + " needs an origin within +-1e18, a unit direction and " +
                 "0 <= tnear <= tfar");
    }
}

}  // namespace splatray
