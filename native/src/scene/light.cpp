#include "scene/light.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace splatray {
namespace {

constexpr float kPi = 3.14159265358979f;
constexpr float kInf = std::numeric_limits<float>::infinity();

// An orthonormal basis around unit n.
void basis(Vec3 n, Vec3& t, Vec3& b) {
    const float sign = std::copysign(1.0f, n.z);
    const float a = -1.0f / (sign + n.z), c = n.x * n.y * a;
    t = Vec3(1 + sign * n.x * n.x * a, sign * c, -sign * n.x);
    b = Vec3(c, sign + n.y * n.y * a, -n.y);
}

// Uniform direction in the cone of half-angle acos(cos_max) around unit axis.
Vec3 sample_cone(Vec3 axis, float cos_max, float u1, float u2) {
    const float cos_theta = 1 - u1 * (1 - cos_max), sin_theta = std::sqrt(std::max(0.0f, 1 - cos_theta * cos_theta));
    const float phi = 2 * kPi * u2;
    Vec3 t, b;
    basis(axis, t, b);
    return normalize(t * (sin_theta * std::cos(phi)) + b * (sin_theta * std::sin(phi)) + axis * cos_theta);
}

float smoothstep(float x) {
    x = std::clamp(x, 0.0f, 1.0f);
    return x * x * (3 - 2 * x);
}

float spot_mask(const Light& light, Vec3 from_light) {
    const float cos_half = std::cos(light.spot_size / 2), cos_angle = dot(from_light, light.direction);
    const float smooth = (1 - cos_half) * light.spot_blend;
    if (cos_angle <= cos_half) return 0;
    return smooth > 0 ? smoothstep((cos_angle - cos_half) / smooth) : 1;
}

float area_of(const Light& light) {
    const bool round = light.shape == AreaShape::disk || light.shape == AreaShape::ellipse;
    return round ? kPi * light.size_u * light.size_v / 4 : light.size_u * light.size_v;
}

// Radiance of an area light's surface: its power spread over its area and the hemisphere it faces.
Vec3 area_radiance(const Light& light) { return light.color * (light.power / (kPi * area_of(light))); }

}  // namespace

LightSample sample_light(const Light& light, Vec3 p, float u1, float u2) {
    LightSample s{Vec3(0, 0, 1), kInf, Vec3(0, 0, 0), 0, true};
    switch (light.kind) {
        case LightKind::point:
        case LightKind::spot: {
            const Vec3 to_light = light.position - p;
            const float d2 = dot(to_light, to_light), d = std::sqrt(d2);
            if (!(d > 0)) return s;
            const Vec3 axis = to_light * (1 / d);
            const float mask = light.kind == LightKind::spot ? spot_mask(light, -axis) : 1.0f;
            const Vec3 intensity = light.color * (light.power / (4 * kPi) * mask);  // W/sr
            if (light.radius > 0 && d > light.radius) {
                // A sphere: sample the cone it subtends; its radiance is the intensity over its disk's area.
                const float cos_max = std::sqrt(std::max(0.0f, 1 - light.radius * light.radius / d2));
                s.direction = sample_cone(axis, cos_max, u1, u2);
                s.pdf = 1 / (2 * kPi * (1 - cos_max));
                s.distance = d - light.radius;
                s.radiance = intensity * (1 / (kPi * light.radius * light.radius)) * (1 / s.pdf);
                s.delta = false;
                return s;
            }
            s.direction = axis;
            s.distance = d;
            s.radiance = intensity * (1 / d2);
            return s;
        }
        case LightKind::sun: {
            const Vec3 towards = -light.direction;
            const Vec3 irradiance = light.color * light.power;
            s.radiance = irradiance;
            if (light.angle > 0) {
                // A disk of uniform radiance whose irradiance at normal incidence is the strength, as in Cycles:
                // L = S / (pi sin^2 h); over a uniform cone sample, L / pdf = S * 2 / (1 + cos h).
                const float cos_max = std::cos(light.angle / 2);
                s.direction = sample_cone(towards, cos_max, u1, u2);
                s.pdf = 1 / (2 * kPi * (1 - cos_max));
                s.radiance = irradiance * (2 / (1 + cos_max));
                s.delta = false;
            } else {
                s.direction = towards;
            }
            return s;
        }
        case LightKind::area: {
            Vec3 offset;
            if (light.shape == AreaShape::disk || light.shape == AreaShape::ellipse) {
                const float r = std::sqrt(u1), phi = 2 * kPi * u2;
                offset = light.axis_u * (0.5f * light.size_u * r * std::cos(phi)) +
                         light.axis_v * (0.5f * light.size_v * r * std::sin(phi));
            } else {
                offset = light.axis_u * ((u1 - 0.5f) * light.size_u) + light.axis_v * ((u2 - 0.5f) * light.size_v);
            }
            const Vec3 to_light = light.position + offset - p;
            const float d2 = dot(to_light, to_light), d = std::sqrt(d2);
            s.delta = false;
            if (!(d > 0)) return s;
            s.direction = to_light * (1 / d);
            const float cos_light = -dot(s.direction, light.direction);
            if (cos_light <= 0) return s;  // behind the emitter: it lights one side only
            s.distance = d;
            s.pdf = d2 / (area_of(light) * cos_light);
            s.radiance = area_radiance(light) * (1 / s.pdf);
            return s;
        }
    }
    return s;
}

bool hit_light(const Light& light, Vec3 origin, Vec3 direction, float tmax, Vec3& radiance, float& pdf) {
    switch (light.kind) {
        case LightKind::point:
        case LightKind::spot: {
            if (!(light.radius > 0)) return false;
            // The sphere, nearest crossing in front of the origin (an origin inside it sees no sphere: as sampling).
            const Vec3 to_centre = light.position - origin;
            const float d2 = dot(to_centre, to_centre), r2 = light.radius * light.radius;
            if (!(d2 > r2)) return false;
            const float along = dot(to_centre, direction), off2 = d2 - along * along;
            if (along <= 0 || off2 > r2) return false;
            if (!(along - std::sqrt(r2 - off2) < tmax)) return false;
            const float cos_max = std::sqrt(std::max(0.0f, 1 - r2 / d2));
            const float mask = light.kind == LightKind::spot ? spot_mask(light, -normalize(to_centre)) : 1.0f;
            radiance = light.color * (light.power / (4 * kPi) * mask / (kPi * r2));
            pdf = 1 / (2 * kPi * (1 - cos_max));
            return true;
        }
        case LightKind::sun: {
            if (!(light.angle > 0) || std::isfinite(tmax)) return false;
            const float cos_max = std::cos(light.angle / 2);
            if (dot(direction, -light.direction) < cos_max) return false;
            radiance = light.color * (light.power / (kPi * (1 - cos_max * cos_max)));  // S / (pi sin^2 h)
            pdf = 1 / (2 * kPi * (1 - cos_max));
            return true;
        }
        case LightKind::area: {
            const float cos_light = -dot(direction, light.direction);
            if (cos_light <= 0) return false;
            const float t = dot(light.position - origin, light.direction) / dot(direction, light.direction);
            if (!(t > 0 && t < tmax)) return false;
            const Vec3 local = origin + direction * t - light.position;
            const float a = 2 * dot(local, light.axis_u) / light.size_u, b = 2 * dot(local, light.axis_v) / light.size_v;
            const bool round = light.shape == AreaShape::disk || light.shape == AreaShape::ellipse;
            if (round ? a * a + b * b > 1 : (std::fabs(a) > 1 || std::fabs(b) > 1)) return false;
            radiance = area_radiance(light);
            pdf = t * t / (area_of(light) * cos_light);
            return true;
        }
    }
    return false;
}

namespace {

// Blender's equirectangular mapping for world directions (Z up): u runs with -atan2(y, x), v = 1 at the zenith.
void direction_to_uv(Vec3 d, float& u, float& v) {
    u = 0.5f - std::atan2(d.y, d.x) / (2 * kPi);
    v = 0.5f + std::asin(std::clamp(d.z, -1.0f, 1.0f)) / kPi;
}

Vec3 uv_to_direction(float u, float v) {
    const float phi = (0.5f - u) * 2 * kPi, theta = (v - 0.5f) * kPi;
    return Vec3(std::cos(theta) * std::cos(phi), std::cos(theta) * std::sin(phi), std::sin(theta));
}

float luminance(Vec3 c) { return 0.2126f * c.x + 0.7152f * c.y + 0.0722f * c.z; }

}  // namespace

World::World(Texture image, float strength) : image_(std::move(image)), strength_(strength) {
    const int w = image_.width, h = image_.height;
    row_cdf_.assign(h + 1, 0);
    column_cdf_.assign(size_t(h) * (w + 1), 0);
    for (int y = 0; y < h; ++y) {
        // Rows near the poles cover less solid angle: weight by the cosine of the latitude.
        const float latitude = (0.5f - (y + 0.5f) / h) * kPi, solid = std::cos(latitude);
        float* cdf = column_cdf_.data() + size_t(y) * (w + 1);
        for (int x = 0; x < w; ++x) cdf[x + 1] = cdf[x] + luminance(image_.texel(x, y)) * solid + 1e-8f;
        row_cdf_[y + 1] = row_cdf_[y] + cdf[w];
    }
    total_weight_ = row_cdf_[h];
}

Vec3 World::radiance(Vec3 direction) const {
    if (image_.width == 0) return color_;
    float u, v;
    direction_to_uv(direction, u, v);
    return image_.sample(u, v) * strength_;
}

Vec3 World::sample(float u1, float u2, float& pdf) const {
    if (image_.width == 0) {
        const float z = 1 - 2 * u1, r = std::sqrt(std::max(0.0f, 1 - z * z)), phi = 2 * kPi * u2;
        pdf = 1 / (4 * kPi);
        return Vec3(r * std::cos(phi), r * std::sin(phi), z);
    }
    const int w = image_.width, h = image_.height;
    const float row_target = u1 * total_weight_;
    const int y = std::clamp(int(std::upper_bound(row_cdf_.begin(), row_cdf_.end(), row_target) - row_cdf_.begin()) - 1, 0, h - 1);
    const float* cdf = column_cdf_.data() + size_t(y) * (w + 1);
    const float column_target = u2 * cdf[w];
    const int x = std::clamp(int(std::upper_bound(cdf, cdf + w + 1, column_target) - cdf) - 1, 0, w - 1);
    const float fx = (column_target - cdf[x]) / std::max(cdf[x + 1] - cdf[x], 1e-30f);
    const float fy = (row_target - row_cdf_[y]) / std::max(row_cdf_[y + 1] - row_cdf_[y], 1e-30f);
    const Vec3 d = uv_to_direction((x + fx) / w, 1 - (y + fy) / h);
    pdf = this->pdf(d);
    return d;
}

float World::pdf(Vec3 direction) const {
    if (image_.width == 0) return 1 / (4 * kPi);
    float u, v;
    direction_to_uv(direction, u, v);
    const int w = image_.width, h = image_.height;
    const int x = std::clamp(int(u * w), 0, w - 1), y = std::clamp(int((1 - v) * h), 0, h - 1);
    const float* cdf = column_cdf_.data() + size_t(y) * (w + 1);
    const float p_pixel = (cdf[x + 1] - cdf[x]) / total_weight_;
    const float cos_latitude = std::cos((0.5f - (y + 0.5f) / h) * kPi);
    // A pixel spans (2 pi / w) x (pi / h) in (longitude, latitude), cos(latitude) of solid angle per unit.
    return p_pixel / (2 * kPi * kPi / (float(w) * h) * std::max(cos_latitude, 1e-6f));
}

}  // namespace splatray
