// A unidirectional path tracer with next-event estimation and multiple importance sampling. Every ray, camera
// or bounce, first composites the Gaussians in front of its surface (the render method's job), so splats are seen
// in mirrors and through glass; shadow rays are attenuated by the Gaussians they cross.
#include "render/path.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "render/bsdf.h"
#include "render/methods.h"

namespace splatray {
namespace {

constexpr float kInf = std::numeric_limits<float>::infinity();

struct SurfaceInteraction {
    Vec3 p, ng, ns;      // position; geometric and shading normals, both facing the incoming ray
    float u = 0, v = 0;  // texture coordinates
    const Material* material;
    Vec3 base_color;
    bool entering;       // the ray arrived on the side the triangle's winding faces
};

Vec3 transpose_times(const Mat3& m, Vec3 v) { return m.column(0) * v.x + m.column(1) * v.y + m.column(2) * v.z; }

bool finite(Vec3 v) { return std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z); }

bool interact(const Scene& scene, const Ray& ray, const SurfaceHit& hit, SurfaceInteraction& si) {
    const Instance& instance = scene.instance(hit.instance);
    const Mesh& mesh = scene.mesh(instance.prototype);
    const uint32_t* corner = mesh.triangles.data() + 3 * size_t(hit.triangle);
    const Vec3 p0(&mesh.vertices[3 * corner[0]]), p1(&mesh.vertices[3 * corner[1]]), p2(&mesh.vertices[3 * corner[2]]);
    const float b0 = 1 - hit.u - hit.v;
    si.p = instance.object_to_world.point(p0 * b0 + p1 * hit.u + p2 * hit.v);
    // Normals go to world space with the inverse transpose.
    Vec3 ng = normalize(transpose_times(instance.world_to_object.linear, cross(p1 - p0, p2 - p0)));
    if (!finite(ng)) return false;
    Vec3 ns = ng;
    if (!mesh.normals.empty()) {
        const Vec3 n0(&mesh.normals[3 * corner[0]]), n1(&mesh.normals[3 * corner[1]]), n2(&mesh.normals[3 * corner[2]]);
        const Vec3 interpolated = normalize(transpose_times(instance.world_to_object.linear, n0 * b0 + n1 * hit.u + n2 * hit.v));
        if (finite(interpolated)) ns = dot(interpolated, ng) < 0 ? -interpolated : interpolated;
    }
    si.entering = dot(ray.direction, ng) < 0;
    if (!si.entering) {
        ng = -ng;
        ns = -ns;
    }
    // An interpolated normal facing away from the viewer (grazing smooth shading) would leak light: use the face's.
    if (dot(ns, ray.direction) >= 0) ns = ng;
    si.ng = ng;
    si.ns = ns;
    if (!mesh.uvs.empty()) {
        si.u = mesh.uvs[2 * corner[0]] * b0 + mesh.uvs[2 * corner[1]] * hit.u + mesh.uvs[2 * corner[2]] * hit.v;
        si.v = mesh.uvs[2 * corner[0] + 1] * b0 + mesh.uvs[2 * corner[1] + 1] * hit.u + mesh.uvs[2 * corner[2] + 1] * hit.v;
    }
    si.material = &scene.material(mesh.material_ids.empty() ? 0 : mesh.material_ids[hit.triangle]);
    const int texture = si.material->base_color_texture;
    si.base_color = texture >= 0 && size_t(texture) < scene.texture_count() ? scene.texture(texture).sample(si.u, si.v)
                                                                          : si.material->base_color;
    return true;
}

// A ray start just off the surface, on the side the new direction leaves to.
Vec3 offset_origin(Vec3 p, Vec3 ng, Vec3 direction) {
    const float scale = 1 + std::max({std::fabs(p.x), std::fabs(p.y), std::fabs(p.z)});
    const float eps = 1e-4f * scale;
    return p + ng * (dot(direction, ng) > 0 ? eps : -eps);
}

float power_heuristic(float a, float b) { return a * a / (a * a + b * b); }

bool is_black(Vec3 c) { return !(c.x > 0 || c.y > 0 || c.z > 0); }

// Which lights a shading point samples: all of them when there are few (no selection noise), else one at random.
class LightPicker {
public:
    static constexpr size_t kSampleAllUpTo = 8;

    LightPicker(const Scene& scene) : lights_(scene.lights()), world_(!scene.world().is_black()) {}
    size_t count() const { return lights_.size() + (world_ ? 1 : 0); }
    bool samples_all() const { return count() <= kSampleAllUpTo; }
    // The chance that a given light is sampled at a shading point.
    float probability() const { return !count() ? 0.0f : samples_all() ? 1.0f : 1.0f / float(count()); }
    bool world_is_sampled() const { return world_; }

private:
    const std::vector<Light>& lights_;
    bool world_;
};

// The Gaussians a shadow ray crosses, kept to multiply in those in front of the surface it ends at.
class ShadowHits final : public HitCollector {
public:
    float add(GaussianHit hit, float tfar) override {
        hits_.push_back(hit);
        return tfar;
    }
    float transmittance_before(float t) const {
        float transmittance = 1;
        for (const GaussianHit& hit : hits_)
            if (hit.t < t) transmittance *= 1 - hit.alpha;
        return transmittance;
    }

private:
    std::vector<GaussianHit> hits_;
};

// Transmittance along a shadow ray: through the Gaussians, and through surfaces whose material's alpha lets
// (1 - alpha) pass (as Cycles' transparent shadows, up to transparent_bounces surfaces); 0 when opaque matter blocks.
float shadow_transmittance(const Scene& scene, Ray ray, const RenderSettings& settings) {
    const GaussianResponse response(settings.alpha_min, settings.alpha_max);
    const bool volume = settings.method == Method::volume;  // the density field's transmittance, not the particles'
    if (!scene.has_cutout_materials() && !volume)
        return scene.bvh().transmittance(ray, response, settings.transmittance_min);
    float transmittance = 1;
    for (int crossed = 0; crossed <= settings.transparent_bounces; ++crossed) {
        SurfaceHit hit;
        if (volume) {
            transmittance *= volume_transmittance(scene, ray, settings, hit);
        } else {
            ShadowHits gaussians;
            hit = scene.bvh().intersect(ray, GaussianHit::all_up_to(ray.tnear), response, gaussians);
            transmittance *= gaussians.transmittance_before(hit.valid() ? hit.t : kInf);
        }
        if (!hit.valid()) return transmittance;
        const Mesh& mesh = scene.mesh(scene.instance(hit.instance).prototype);
        transmittance *= 1 - scene.material(mesh.material_ids.empty() ? 0 : mesh.material_ids[hit.triangle]).alpha;
        if (transmittance < settings.transmittance_min) return 0;
        ray.tnear = hit.t * (1 + 1e-5f) + 1e-5f;
    }
    return 0;
}

GaussianSegment trace_segment(const Scene& scene, const Ray& ray, const RenderSettings& settings) {
    GaussianSegment segment;
    trace_gaussians(scene, &ray, 1, settings, &segment);
    return segment;
}

// Light arriving at the surface from light `index` (the world when it is past the scene's lights), through the
// Gaussians, weighted against BSDF sampling.
Vec3 light_contribution(const Scene& scene, const SurfaceInteraction& si, Vec3 wo, const Bsdf& bsdf, size_t index,
                        float pick_probability, const RenderSettings& settings, Sampler& sampler) {
    const float u1 = sampler.next(), u2 = sampler.next();
    LightSample ls;
    if (index < scene.lights().size()) {
        ls = sample_light(scene.lights()[index], si.p, u1, u2);
    } else {
        float pdf;
        ls.direction = scene.world().sample(u1, u2, pdf);
        ls.distance = kInf;
        ls.pdf = pdf;
        ls.delta = false;
        ls.radiance = pdf > 0 ? scene.world().radiance(ls.direction) * (1 / pdf) : Vec3(0, 0, 0);
    }
    if (is_black(ls.radiance)) return Vec3(0, 0, 0);
    float bsdf_pdf;
    const Vec3 f = bsdf.eval(wo, ls.direction, bsdf_pdf);
    if (is_black(f)) return Vec3(0, 0, 0);
    Ray shadow{offset_origin(si.p, si.ng, ls.direction), ls.direction, 0,
               std::isfinite(ls.distance) ? ls.distance * (1 - 1e-4f) : kInf};
    const float transmittance = shadow_transmittance(scene, shadow, settings);
    if (transmittance <= 0) return Vec3(0, 0, 0);
    const float weight = ls.delta ? 1.0f : power_heuristic(ls.pdf * pick_probability, bsdf_pdf);
    return f * ls.radiance * (transmittance * weight / pick_probability);
}

Vec3 direct_light(const Scene& scene, const SurfaceInteraction& si, Vec3 wo, const Bsdf& bsdf,
                  const LightPicker& picker, const RenderSettings& settings, Sampler& sampler) {
    if (!picker.count() || !bsdf.has_non_delta_lobes()) return Vec3(0, 0, 0);
    if (!picker.samples_all()) {
        const size_t index = std::min(size_t(sampler.next() * picker.count()), picker.count() - 1);
        return light_contribution(scene, si, wo, bsdf, index, picker.probability(), settings, sampler);
    }
    Vec3 total(0, 0, 0);
    for (size_t index = 0; index < picker.count(); ++index)
        total += light_contribution(scene, si, wo, bsdf, index, 1.0f, settings, sampler);
    return total;
}

// Lights of some size (areas, spheres, suns' disks) a ray meets before `tmax`, weighted against light sampling
// unless that could not have found them.
Vec3 light_emission(const Scene& scene, const Ray& ray, float tmax, bool unweighted, float bsdf_pdf,
                    const LightPicker& picker) {
    Vec3 total(0, 0, 0);
    for (const Light& light : scene.lights()) {
        Vec3 radiance;
        float pdf;
        if (!hit_light(light, ray.origin, ray.direction, tmax, radiance, pdf)) continue;
        total += radiance * (unweighted ? 1.0f : power_heuristic(bsdf_pdf, pdf * picker.probability()));
    }
    return total;
}

// Cycles' clamp: a sample's light scaled down to a sum of RGB of `limit` (0: no limit).
Vec3 clamped(Vec3 light, float limit) {
    const float sum = std::fabs(light.x) + std::fabs(light.y) + std::fabs(light.z);
    return limit > 0 && sum > limit ? light * (limit / sum) : light;
}

}  // namespace

PathSample trace_path(const Scene& scene, const Ray& camera_ray, const GaussianSegment& first,
                      const RenderSettings& settings, Sampler& sampler) {
    PathSample out;
    const LightPicker picker(scene);
    Ray ray = camera_ray;
    GaussianSegment segment = first;
    Vec3 throughput(1, 1, 1);
    bool camera = true;         // still on the camera ray (transparent surfaces keep it so)
    // The denoising guides are taken past mirror-like bounces, at the first rough surface, as Cycles' are: the
    // denoiser then knows what a mirror or glass shows for detail, not noise.
    bool guides = true;
    Vec3 guide_throughput(1, 1, 1);
    bool last_delta = true;     // the last bounce could not have been found by light sampling
    float last_pdf = 0;
    int bounces = 0, diffuse = 0, glossy = 0, transmission = 0, transparent = 0;
    bool emission_only = false;  // the ray past the last bounce: it only gathers the light it meets
    bool after_diffuse = false;  // a diffuse bounce lies behind: caustics may be left out
    float min_ray_pdf = kInf;    // the smallest pdf of the non-delta bounces behind (Filter Glossy)
    // Light found by the current ray counts as direct (sample_clamp_direct) when the ray left the camera or the
    // first surface, as indirect past that; light sampled at a surface, as direct at the first one.
    const auto gather = [&](Vec3 light, int bounce) {
        out.radiance += clamped(light, bounce > 0 ? settings.sample_clamp_indirect : settings.sample_clamp_direct);
    };
    out.composited = first.composited;
    for (;;) {
        out.traversals += segment.traversals;
        // Every segment, seen by the camera or in a mirror, is decoded the same way: a mirror shows the splats as
        // the camera does.
        const Vec3 gaussians = segment.light.scene_linear();
        gather(throughput * gaussians, bounces - 1);
        if (camera) {
            const float covered = (1 - out.alpha) * (1 - segment.transmittance);
            out.alpha += covered;
            out.gaussian_alpha += covered;
            out.depth_sum += segment.depth_sum;
            out.depth_weight += 1 - segment.transmittance;
            if (!std::isfinite(out.median_depth)) out.median_depth = segment.median_t;
        }
        if (guides) {
            out.denoising_albedo += guide_throughput * gaussians;
            guide_throughput *= segment.transmittance;
        }
        // A camera ray that the Gaussians saturate never learns of the surface behind them: ask the meshes alone,
        // for the mesh matte.
        if (camera && !segment.surface.valid() && segment.transmittance < settings.transmittance_min &&
            scene.has_surfaces() && scene.bvh().blocked_by_surfaces(ray))
            out.surface_coverage = 1;
        throughput *= segment.transmittance;
        const float tmax = segment.surface.valid() ? segment.surface.t : kInf;
        gather(throughput * light_emission(scene, ray, tmax, camera || last_delta, last_pdf, picker), bounces - 1);

        if (!segment.surface.valid()) {
            if (!(camera && settings.transparent_background)) {
                const bool unweighted = camera || last_delta || !picker.world_is_sampled();
                const float weight = unweighted ? 1.0f : power_heuristic(last_pdf, scene.world().pdf(ray.direction) * picker.probability());
                gather(throughput * scene.world().radiance(ray.direction) * weight, bounces - 1);
                if (camera) out.alpha = 1;
            }
            break;
        }
        SurfaceInteraction si;
        if (!interact(scene, ray, segment.surface, si)) break;
        if (emission_only) {
            gather(throughput * si.material->emission, bounces - 1);
            break;
        }
        const Material& material = *si.material;
        const bool passes_through = material.alpha < 1 && sampler.next() >= material.alpha;
        if (camera && !passes_through) {
            const float visible = 1 - out.alpha;  // what the Gaussians in front leave of the pixel
            out.alpha = 1;
            out.surface_coverage = 1;
            out.depth_sum += visible * segment.surface.t;
            out.depth_weight += visible;
            if (!std::isfinite(out.median_depth)) out.median_depth = segment.surface.t;
            out.normal = si.ns;
        }
        if (passes_through) {
            if (++transparent > settings.transparent_bounces) break;
            ray.origin = offset_origin(si.p, si.ng, ray.direction);
            ray.tnear = 0;
            ray.tfar = kInf;
            ray.seed = uint32_t(sampler.next() * 4294967040.0f);
            segment = trace_segment(scene, ray, settings);
            continue;
        }
        gather(throughput * material.emission, bounces - 1);

        Bsdf bsdf(material, si.base_color, si.ns, si.entering);
        const bool follow_guides = guides && bsdf.mostly_specular();
        if (guides && !follow_guides) {
            out.denoising_albedo += guide_throughput * si.base_color;
            out.denoising_normal = si.ns;
            guides = false;
        }
        // Filter Glossy (as Cycles): past blurry bounces, sharp glossy lobes are roughened, so that light sampling
        // finds the lights they would only meet by chance.
        if (settings.blur_glossy > 0) {
            const float blur_pdf = min_ray_pdf / settings.blur_glossy;
            if (blur_pdf < 1) bsdf.blur(0.5f * std::sqrt(1 - blur_pdf));
        }
        if (after_diffuse) bsdf.leave_out(!settings.caustics_reflective, !settings.caustics_refractive);
        const Vec3 wo = -ray.direction;
        gather(throughput * direct_light(scene, si, wo, bsdf, picker, settings, sampler), bounces);

        BsdfSample bs;
        const float u0 = sampler.next(), u1 = sampler.next(), u2 = sampler.next();
        if (!bsdf.sample(wo, u0, u1, u2, bs)) break;
        // The shading normal may send a reflection below the surface or a refraction above it: drop those.
        if ((bs.lobe == Lobe::transmission) != (dot(bs.wi, si.ng) < 0)) break;
        int& lobe_bounces = bs.lobe == Lobe::diffuse ? diffuse : bs.lobe == Lobe::glossy ? glossy : transmission;
        const int lobe_limit = bs.lobe == Lobe::diffuse ? settings.diffuse_bounces
                             : bs.lobe == Lobe::glossy  ? settings.glossy_bounces
                                                        : settings.transmission_bounces;
        ++bounces;
        // Past a bounce limit the sampled ray is still traced, for the light it reaches directly: it is the BSDF
        // half of the multiple importance sampling that light sampling at this surface relies on (as Cycles).
        emission_only = bounces > settings.max_bounces || ++lobe_bounces > lobe_limit;
        throughput *= bs.weight;
        if (follow_guides) guide_throughput *= bs.weight;
        if (!emission_only && bounces > settings.russian_roulette_after) {
            const float survive = std::min(1.0f, std::max({throughput.x, throughput.y, throughput.z}));
            if (!(sampler.next() < survive)) break;
            throughput *= 1 / survive;
        }
        camera = false;
        last_delta = bs.delta;
        last_pdf = bs.pdf;
        if (!bs.delta) min_ray_pdf = std::min(min_ray_pdf, bs.pdf);
        after_diffuse = after_diffuse || bs.lobe == Lobe::diffuse;
        ray = Ray{offset_origin(si.p, si.ng, bs.wi), bs.wi, 0, kInf, uint32_t(sampler.next() * 4294967040.0f)};
        segment = trace_segment(scene, ray, settings);
    }
    return out;
}

}  // namespace splatray
