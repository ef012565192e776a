// Display-referred splats in scene-linear light transport (docs/rendering_model.md, Colour).
#pragma once

#include <cmath>

#include "math/vec.h"

namespace splatray {

// The sRGB transfer curve's inverse (IEC 61966-2-1), for a display-referred value in [0, 1] (clamped to it).
inline float srgb_to_linear(float v) {
    v = std::fmin(std::fmax(v, 0.0f), 1.0f);
    return v <= 0.04045f ? v * (1 / 12.92f) : std::pow((v + 0.055f) * (1 / 1.055f), 2.4f);
}

// A Gaussian's colour seen along a ray.
struct GaussianColor {
    Vec3 unlit;                    // its SH colour, in its cloud's colour space
    float lighting = 1;            // lit splats' light factor (1 unless the instance is lit)
    bool display_referred = true;  // its cloud's colours are sRGB-encoded
    Vec3 lit() const { return unlit * lighting; }
};

// A ray segment's Gaussians split by colour space: the scene-linear ones' light as it is, and the display-referred
// ones' unlit composite with its weight (sum of T alpha) and that weight times their light factors. Decoding the
// display-referred composite as a whole keeps a camera ray's image exactly the composite that training compared with
// the photos; decoding each splat's colour before compositing would not, where splats are partly transparent.
struct SplitRadiance {
    Vec3 linear, display;
    float display_weight = 0, display_lighting = 0;

    void add(const GaussianColor& c, float weight) {
        if (!c.display_referred) {
            linear += c.lit() * weight;
            return;
        }
        display += c.unlit * weight;
        display_weight += weight;
        display_lighting += weight * c.lighting;
    }
    void add_scaled(const SplitRadiance& other, float scale) {
        linear += other.linear * scale;
        display += other.display * scale;
        display_weight += other.display_weight * scale;
        display_lighting += other.display_lighting * scale;
    }
    // Scene-linear radiance: the display-referred composite, unpremultiplied by its weight, sRGB-decoded and weighted
    // again, with its Gaussians' mean light factor.
    Vec3 scene_linear() const {
        if (!(display_weight > 0)) return linear;
        const Vec3 mean = display * (1 / display_weight);
        return linear + Vec3(srgb_to_linear(mean.x), srgb_to_linear(mean.y), srgb_to_linear(mean.z)) * display_lighting;
    }
};

}  // namespace splatray
