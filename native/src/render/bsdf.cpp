#include "render/bsdf.h"

#include <algorithm>
#include <cmath>

namespace splatray {
namespace {

constexpr float kPi = 3.14159265358979f;
constexpr float kMinAlpha = 1e-4f;  // below this GGX roughness a lobe is a perfect mirror / perfect refraction

float luminance(Vec3 c) { return 0.2126f * c.x + 0.7152f * c.y + 0.0722f * c.z; }

// Unpolarised Fresnel reflectance of a dielectric; eta = transmitted IOR / incident IOR.
float fresnel_dielectric(float cos_i, float eta) {
    const float c = std::fabs(cos_i), g2 = eta * eta - 1 + c * c;
    if (g2 <= 0) return 1;  // total internal reflection
    const float g = std::sqrt(g2), a = (g - c) / (g + c), b = (c * (g + c) - 1) / (c * (g - c) + 1);
    return 0.5f * a * a * (1 + b * b);
}

Vec3 fresnel_schlick(Vec3 f0, float cos_i) {
    const float w = std::pow(1 - std::clamp(cos_i, 0.0f, 1.0f), 5.0f);
    return f0 + (Vec3(1, 1, 1) - f0) * w;
}

// GGX (Trowbridge-Reitz) in the local frame, z = normal.
float ggx_d(Vec3 m, float alpha) {
    const float a2 = alpha * alpha, c2 = m.z * m.z, k = c2 * (a2 - 1) + 1;
    return a2 / (kPi * k * k);
}
float ggx_lambda(Vec3 v, float alpha) {
    const float c2 = v.z * v.z;
    if (c2 <= 0) return 1e30f;
    return 0.5f * (-1 + std::sqrt(1 + alpha * alpha * (1 - c2) / c2));
}
float ggx_g1(Vec3 v, float alpha) { return 1 / (1 + ggx_lambda(v, alpha)); }
float ggx_g2(Vec3 wo, Vec3 wi, float alpha) { return 1 / (1 + ggx_lambda(wo, alpha) + ggx_lambda(wi, alpha)); }

// A microfacet normal from the distribution of normals visible from wo (Heitz 2018).
Vec3 sample_visible_normal(Vec3 wo, float alpha, float u1, float u2) {
    const Vec3 vh = normalize(Vec3(alpha * wo.x, alpha * wo.y, wo.z));
    const float lensq = vh.x * vh.x + vh.y * vh.y;
    const Vec3 t1 = lensq > 0 ? Vec3(-vh.y, vh.x, 0) * (1 / std::sqrt(lensq)) : Vec3(1, 0, 0);
    const Vec3 t2 = cross(vh, t1);
    const float r = std::sqrt(u1), phi = 2 * kPi * u2, s = 0.5f * (1 + vh.z);
    const float p1 = r * std::cos(phi), p2 = (1 - s) * std::sqrt(std::max(0.0f, 1 - p1 * p1)) + s * r * std::sin(phi);
    const Vec3 nh = t1 * p1 + t2 * p2 + vh * std::sqrt(std::max(0.0f, 1 - p1 * p1 - p2 * p2));
    return normalize(Vec3(alpha * nh.x, alpha * nh.y, std::max(1e-6f, nh.z)));
}

// pdf of a reflected direction through visible-normal sampling.
float reflection_pdf(Vec3 wo, Vec3 m, float alpha) { return ggx_g1(wo, alpha) * ggx_d(m, alpha) / (4 * wo.z); }

Vec3 reflect(Vec3 wo, Vec3 m) { return m * (2 * dot(wo, m)) - wo; }

bool refract(Vec3 wo, Vec3 m, float eta, Vec3& wi) {
    const float cos_o = dot(wo, m), sin2_t = (1 - cos_o * cos_o) / (eta * eta);
    if (sin2_t >= 1) return false;
    wi = normalize(-wo * (1 / eta) + m * (cos_o / eta - std::sqrt(1 - sin2_t)));
    return true;
}

// Half vector of a refraction from wo into wi, on wo's side; false when wi does not refract from wo.
bool refraction_half_vector(Vec3 wo, Vec3 wi, float eta, Vec3& m) {
    m = wo + wi * eta;
    const float len = length(m);
    if (!(len > 0)) return false;
    m = m * (-1 / len);
    if (m.z < 0) m = -m;
    return dot(wo, m) > 0 && dot(wi, m) < 0;
}

float refraction_jacobian(Vec3 wo, Vec3 wi, Vec3 m, float eta) {
    const float denom = dot(wo, m) + eta * dot(wi, m);
    return eta * eta * std::fabs(dot(wi, m)) / (denom * denom);
}

void basis(Vec3 n, Vec3& t, Vec3& b) {
    const float sign = std::copysign(1.0f, n.z);
    const float a = -1.0f / (sign + n.z), c = n.x * n.y * a;
    t = Vec3(1 + sign * n.x * n.x * a, sign * c, -sign * n.x);
    b = Vec3(c, sign + n.y * n.y * a, -n.y);
}

}  // namespace

Bsdf::Bsdf(const Material& material, Vec3 base_color, Vec3 n, bool entering)
    : base_color_(base_color), n_(n) {
    basis(n_, t_, b_);
    const float roughness = std::clamp(material.roughness, 0.0f, 1.0f);
    alpha_ = roughness * roughness;
    all_delta_ = alpha_ < kMinAlpha;
    eta_ = entering ? material.ior : 1 / material.ior;
    const float r = (material.ior - 1) / (material.ior + 1);
    dielectric_f0_ = std::clamp(r * r * 2 * material.specular, 0.0f, 0.99f);
    const float metallic = std::clamp(material.metallic, 0.0f, 1.0f);
    const float transmission = std::clamp(material.transmission, 0.0f, 1.0f);
    weights_[0] = (1 - metallic) * (1 - transmission);
    weights_[1] = metallic;
    weights_[2] = (1 - metallic) * transmission;
    // The diffuse base is never a delta lobe.
    if (weights_[0] > 0) all_delta_ = false;
}

void Bsdf::blur(float min_alpha) {
    alpha_ = std::max(alpha_, min_alpha);
    all_delta_ = all_delta_ && alpha_ < kMinAlpha;
}

namespace {
// The IOR whose normal reflectance is f0.
float ior_from_f0(float f0) {
    const float s = std::sqrt(f0);
    return (1 + s) / (1 - s);
}
}  // namespace

// Strategies: 0 diffuse, 1 specular layer, 2 metal, 3 glass.
void Bsdf::lobe_probabilities(Vec3 wo, float p[4]) const {
    const float layer = dielectric_f0_ > 0 ? fresnel_dielectric(wo.z, ior_from_f0(dielectric_f0_)) : 0.0f;
    p[0] = weights_[0] * (1 - layer) * std::max(luminance(base_color_), 0.05f);
    p[1] = weights_[0] * layer;
    p[2] = weights_[1];
    p[3] = weights_[2];
    const float sum = p[0] + p[1] + p[2] + p[3];
    for (int i = 0; i < 4; ++i) p[i] = sum > 0 ? p[i] / sum : 0;
}

Vec3 Bsdf::eval(Vec3 wo_world, Vec3 wi_world, float& pdf) const {
    pdf = 0;
    const Vec3 wo = to_local(wo_world), wi = to_local(wi_world);
    if (wo.z <= 0) return Vec3(0, 0, 0);
    float p[4];
    lobe_probabilities(wo, p);
    Vec3 f(0, 0, 0);
    const float layer_ior = dielectric_f0_ > 0 ? ior_from_f0(dielectric_f0_) : 1.0f;
    if (wi.z > 0) {
        const float layer = dielectric_f0_ > 0 ? fresnel_dielectric(wo.z, layer_ior) : 0.0f;
        f += base_color_ * (weights_[0] * (1 - layer) * wi.z / kPi);
        pdf += p[0] * wi.z / kPi;
    }
    if (all_delta_ || alpha_ < kMinAlpha) return f;
    // A lobe left out reflects nothing but keeps its share of the sampling density (its samples end the path).
    const float reflected = reflects_ ? 1.0f : 0.0f, refracted = refracts_ ? 1.0f : 0.0f;
    if (wi.z > 0) {
        const Vec3 m = normalize(wo + wi);
        const float d = ggx_d(m, alpha_), g = ggx_g2(wo, wi, alpha_), cos_om = dot(wo, m);
        const float common = d * g / (4 * wo.z), lobe_pdf = reflection_pdf(wo, m, alpha_);
        if (p[1] > 0) {
            f += Vec3(1, 1, 1) * (reflected * weights_[0] * common * fresnel_dielectric(cos_om, layer_ior));
            pdf += p[1] * lobe_pdf;
        }
        if (p[2] > 0) {
            f += fresnel_schlick(base_color_, cos_om) * (reflected * weights_[1] * common);
            pdf += p[2] * lobe_pdf;
        }
        if (p[3] > 0) {
            const float fr = fresnel_dielectric(cos_om, eta_);
            f += Vec3(1, 1, 1) * (reflected * weights_[2] * common * fr);
            pdf += p[3] * fr * lobe_pdf;
        }
    } else if (p[3] > 0) {
        Vec3 m;
        if (!refraction_half_vector(wo, wi, eta_, m)) return f;
        const float fr = fresnel_dielectric(dot(wo, m), eta_);
        const float d = ggx_d(m, alpha_), g = ggx_g2(wo, -wi, alpha_), jac = refraction_jacobian(wo, wi, m, eta_);
        f += transmission_tint() * (refracted * weights_[2] * (1 - fr) * d * g * dot(wo, m) * jac / wo.z);
        pdf += p[3] * (1 - fr) * ggx_g1(wo, alpha_) * dot(wo, m) * d / wo.z * jac;
    }
    return f;
}

bool Bsdf::sample(Vec3 wo_world, float u_lobe, float u1, float u2, BsdfSample& out) const {
    const Vec3 wo = to_local(wo_world);
    if (wo.z <= 0) return false;
    float p[4];
    lobe_probabilities(wo, p);
    int lobe = 0;
    float start = 0;
    while (lobe < 3 && u_lobe >= start + p[lobe]) start += p[lobe++];
    if (p[lobe] <= 0) return false;
    const float u_choice = std::min((u_lobe - start) / p[lobe], 0.99999994f);

    Vec3 wi;
    if (lobe == 0) {
        // Cosine-weighted hemisphere.
        const float r = std::sqrt(u1), phi = 2 * kPi * u2;
        wi = Vec3(r * std::cos(phi), r * std::sin(phi), std::sqrt(std::max(0.0f, 1 - u1)));
        out.lobe = Lobe::diffuse;
    } else {
        const bool smooth = alpha_ < kMinAlpha;
        const Vec3 m = smooth ? Vec3(0, 0, 1) : sample_visible_normal(wo, alpha_, u1, u2);
        out.lobe = Lobe::glossy;
        bool transmit = false;
        float fr = 1;
        if (lobe == 3) {
            fr = fresnel_dielectric(dot(wo, m), eta_);
            transmit = u_choice >= fr && refract(wo, m, eta_, wi);
        }
        if (transmit ? !refracts_ : !reflects_) return false;  // a lobe left out: the path ends
        if (transmit) {
            out.lobe = Lobe::transmission;
        } else {
            wi = reflect(wo, m);
            if (wi.z <= 0) return false;
        }
        if (smooth) {
            // A delta lobe: its weight is the lobe's own, divided by the chance of choosing it.
            Vec3 weight(1, 1, 1);
            if (lobe == 1) weight = Vec3(1, 1, 1) * (weights_[0] * fresnel_dielectric(wo.z, ior_from_f0(dielectric_f0_)));
            if (lobe == 2) weight = fresnel_schlick(base_color_, wo.z) * weights_[1];
            if (lobe == 3) weight = (transmit ? transmission_tint() : Vec3(1, 1, 1)) * weights_[2];  // choice cancels F
            out.wi = to_world(wi);
            out.weight = weight * (1 / p[lobe]);
            out.pdf = 0;
            out.delta = true;
            return true;
        }
    }
    out.wi = to_world(wi);
    out.delta = false;
    float pdf;
    const Vec3 f = eval(wo_world, out.wi, pdf);
    if (!(pdf > 0)) return false;
    out.pdf = pdf;
    out.weight = f * (1 / pdf);
    return true;
}

}  // namespace splatray
