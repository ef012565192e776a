#include "scene/scene.h"

#include <algorithm>
#include <cmath>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <stdexcept>

namespace splatray {
namespace {

Affine inverse(const Affine& a) {
    const auto& m = a.linear.m;
    const float det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) -
                      m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0]) +
                      m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    if (!(std::fabs(det) > 1e-30f) || !std::isfinite(det))
        throw std::invalid_argument("instance matrix is singular or not finite");
    Affine inv;
    const Vec3 c0 = a.linear.column(0), c1 = a.linear.column(1), c2 = a.linear.column(2);
    // Rows of the inverse are the cross products of the columns, over the determinant.
    const Vec3 r0 = cross(c1, c2) * (1 / det), r1 = cross(c2, c0) * (1 / det), r2 = cross(c0, c1) * (1 / det);
    for (int j = 0; j < 3; ++j) {
        inv.linear.m[0][j] = r0[j];
        inv.linear.m[1][j] = r1[j];
        inv.linear.m[2][j] = r2[j];
    }
    inv.translation = -(inv.linear * a.translation);
    return inv;
}

// A row-major 3x4 (or the top of a 4x4) object-to-world matrix.
Affine affine_from_rows(const float* matrix) {
    Affine a;
    for (int r = 0; r < 3; ++r) {
        for (int c = 0; c < 3; ++c) a.linear.m[r][c] = matrix[4 * r + c];
        a.translation[r] = matrix[4 * r + 3];
    }
    return a;
}

}  // namespace

uint32_t Scene::add_cloud(std::shared_ptr<const GaussianSet> cloud) {
    clouds_.push_back(std::move(cloud));
    bvh_.reset();
    return uint32_t(clouds_.size() - 1);
}

uint32_t Scene::add_mesh(std::shared_ptr<const Mesh> mesh) {
    meshes_.push_back(std::move(mesh));
    bvh_.reset();
    return uint32_t(meshes_.size() - 1);
}

uint32_t Scene::add_instance(InstanceKind kind, uint32_t prototype, const float* matrix, bool lit) {
    const size_t count = kind == InstanceKind::cloud ? clouds_.size() : meshes_.size();
    if (prototype >= count) throw std::out_of_range("instance of an unknown prototype");
    Instance instance{kind, prototype, {}, {}, lit && kind == InstanceKind::cloud, {}};
    place(instance, matrix);
    instances_.push_back(instance);
    bvh_.reset();
    return uint32_t(instances_.size() - 1);
}

void Scene::set_instance_matrix(uint32_t id, const float* matrix) {
    if (id >= instances_.size()) throw std::out_of_range("no instance with this id");
    Instance& instance = instances_[id];
    place(instance, matrix);
    if (bvh_) {
        bvh_->set_instance_transform(id, instance.object_to_world);
        moved_ = true;
    }
}

void Scene::place(Instance& instance, const float* matrix) const {
    const Affine object_to_world = affine_from_rows(matrix);
    const Affine world_to_object = inverse(object_to_world);
    const Affine& m = world_to_object;
    bool invertible = std::isfinite(m.translation.x) && std::isfinite(m.translation.y) && std::isfinite(m.translation.z);
    for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) invertible = invertible && std::isfinite(m.linear.m[r][c]);
    if (!invertible) throw std::invalid_argument("instance matrix is not finite and invertible");
    const Box box = prototype_reach(instance.kind, instance.prototype);
    const bool empty = !(box.lower.x <= box.upper.x);
    for (int corner = 0; corner < 8 && !empty; ++corner) {
        const Vec3 p(corner & 1 ? box.upper.x : box.lower.x, corner & 2 ? box.upper.y : box.lower.y,
                     corner & 4 ? box.upper.z : box.lower.z);
        if (!within_reach(object_to_world.point(p)))
            throw std::invalid_argument("instance matrix places its geometry beyond +-1e18, which the ray tracer "
                                        "cannot hold");
    }
    // Assigned only once both checks passed: a refused matrix changes nothing.
    instance.object_to_world = object_to_world;
    instance.world_to_object = world_to_object;
}

Box Scene::prototype_reach(InstanceKind kind, uint32_t prototype) const {
    if (kind == InstanceKind::cloud) return clouds_[prototype]->reach();
    Box box{Vec3(INFINITY, INFINITY, INFINITY), Vec3(-INFINITY, -INFINITY, -INFINITY)};
    const std::vector<float>& v = meshes_[prototype]->vertices;
    for (size_t i = 0; i < v.size(); i += 3)
        for (int a = 0; a < 3; ++a) {
            box.lower[a] = std::min(box.lower[a], v[i + a]);
            box.upper[a] = std::max(box.upper[a], v[i + a]);
        }
    return box;
}

void Scene::prepare(const BoundSettings& bounds) {
    if (prepared_for(bounds)) return;
    if (bvh_ && built_for_ == bounds) {
        // Only instances moved: the prototypes' BVHs stand, the top level is rebuilt.
        bvh_->commit();
        moved_ = false;
        for (Instance& i : instances_)
            if (i.lit) compute_light_factors(i);
        return;
    }
    auto bvh = std::make_unique<Bvh>(quick_build_);
    std::vector<uint32_t> cloud_prototypes, mesh_prototypes;
    for (const auto& c : clouds_) cloud_prototypes.push_back(bvh->add_cloud_prototype(*c, bounds.alpha_min, bounds.bound_scale));
    for (const auto& m : meshes_)
        mesh_prototypes.push_back(bvh->add_mesh_prototype(m->vertices.data(), m->vertices.size() / 3,
                                                          m->triangles.data(), m->triangles.size() / 3));
    for (const Instance& i : instances_) {
        const bool surface = i.kind == InstanceKind::mesh;
        bvh->add_instance((surface ? mesh_prototypes : cloud_prototypes)[i.prototype], i.object_to_world, surface);
    }
    bvh->commit();
    bvh_ = std::move(bvh);
    built_for_ = bounds;
    moved_ = false;
    for (Instance& i : instances_)
        if (i.lit) compute_light_factors(i);
}

void Scene::compute_light_factors(Instance& instance) const {
    const GaussianSet& cloud = *clouds_[instance.prototype];
    instance.light_factors.assign(cloud.size(), 1.0f);
    if (lights_.empty()) return;
    tbb::parallel_for(tbb::blocked_range<size_t>(0, cloud.size(), 1024), [&](const tbb::blocked_range<size_t>& range) {
        for (size_t g = range.begin(); g != range.end(); ++g) {
            const Vec3 p = instance.object_to_world.point(cloud.particle(g).mean);
            const float scale = 1e-4f * (1 + std::max({std::fabs(p.x), std::fabs(p.y), std::fabs(p.z)}));
            float lit = 0, total = 0;
            for (const Light& light : lights_) {
                // The light's centre as seen from the Gaussian, weighted by the light it would get unshadowed.
                const LightSample ls = sample_light(light, p, 0.5f, 0.5f);
                const float weight = ls.radiance.x + ls.radiance.y + ls.radiance.z;
                if (!(weight > 0)) continue;
                total += weight;
                const Ray shadow{p, ls.direction, scale, std::isfinite(ls.distance) ? ls.distance * (1 - 1e-4f) : INFINITY};
                if (!bvh_->blocked_by_surfaces(shadow)) lit += weight;
            }
            instance.light_factors[g] = total > 0 ? lit / total : 1.0f;
        }
    });
}

size_t Scene::gaussian_count() const {
    size_t n = 0;
    for (const auto& c : clouds_) n += c->size();
    return n;
}

size_t Scene::memory_bytes() const {
    size_t n = 0;
    for (const auto& c : clouds_) n += c->memory_bytes();
    for (const auto& m : meshes_) n += m->memory_bytes();
    return n;
}

}  // namespace splatray
