// The Principled BSDF subset of scene/material.h: Lambert diffuse under a dielectric GGX layer, GGX metal, and
// dielectric glass (smooth or GGX-rough), in a local frame around the shading normal.
#pragma once

#include <cmath>

#include "math/vec.h"
#include "scene/material.h"

namespace splatray {

enum class Lobe { diffuse, glossy, transmission };

struct BsdfSample {
    Vec3 wi;          // world space, unit
    Vec3 weight;      // f * |cos| / pdf
    float pdf = 0;    // solid angle; 0 for a delta lobe
    bool delta = false;
    Lobe lobe = Lobe::diffuse;
};

class Bsdf {
public:
    // n: shading normal facing the outgoing direction's side; entering: the outgoing direction is outside.
    Bsdf(const Material& material, Vec3 base_color, Vec3 n, bool entering);

    // f * |cos(wi)| and the pdf of sample() producing wi (the non-delta lobes only).
    Vec3 eval(Vec3 wo, Vec3 wi, float& pdf) const;
    bool sample(Vec3 wo, float u_lobe, float u1, float u2, BsdfSample& out) const;
    // Filter Glossy: the glossy lobes at least this GGX alpha (roughness^2) rough.
    void blur(float min_alpha);
    // Leaves out glossy reflection or refraction (caustics off after a diffuse bounce): they then reflect nothing.
    void leave_out(bool reflection, bool refraction) {
        reflects_ = !reflection;
        refracts_ = !refraction;
    }
    // Whether light sampling can contribute: some lobe is not a perfect mirror or refraction.
    bool has_non_delta_lobes() const { return !all_delta_; }
    // Cycles' test for its denoising guides: at most a quarter of the weight is in lobes rougher than a near-mirror
    // (GGX alpha 0.075^2), so the guides are taken from what the surface reflects or refracts.
    bool mostly_specular() const {
        const float rough = weights_[0] + (alpha_ > kSpecularAlpha ? weights_[1] + weights_[2] : 0.0f);
        return rough <= 0.25f;  // the weights sum to 1
    }
    Vec3 albedo() const { return base_color_; }

private:
    Vec3 to_local(Vec3 v) const { return Vec3(dot(v, t_), dot(v, b_), dot(v, n_)); }
    Vec3 to_world(Vec3 v) const { return t_ * v.x + b_ * v.y + n_ * v.z; }
    void lobe_probabilities(Vec3 wo_local, float p[4]) const;
    // Each refraction tints by the square root, so a closed glass object (two refractions) shows the base colour,
    // as with Blender's Principled BSDF.
    Vec3 transmission_tint() const {
        return Vec3(std::sqrt(base_color_.x), std::sqrt(base_color_.y), std::sqrt(base_color_.z));
    }

    static constexpr float kSpecularAlpha = 0.075f * 0.075f;

    Vec3 base_color_;
    Vec3 n_, t_, b_;
    float alpha_;         // GGX roughness: roughness^2
    float eta_;           // transmitted-side IOR over outgoing-side IOR
    float dielectric_f0_; // normal reflectance of the specular layer over the diffuse base
    float weights_[3];    // base (diffuse + layer), metal, glass
    bool all_delta_;
    bool reflects_ = true, refracts_ = true;  // the glossy reflections; the refraction
};

}  // namespace splatray
