// Everything a render sees: Gaussian clouds and meshes (stored once), their instances, and the BVH over them.
#pragma once

#include <memory>
#include <vector>

#include "scene/bvh.h"
#include "scene/gaussians.h"
#include "scene/light.h"
#include "scene/material.h"

namespace splatray {

struct Mesh {
    std::vector<float> vertices;       // (n,3) object space
    std::vector<uint32_t> triangles;    // (m,3)
    std::vector<float> normals;         // (n,3) per vertex for smooth shading, or empty
    std::vector<float> uvs;             // (n,2), or empty
    std::vector<uint32_t> material_ids;  // (m) indices into the scene's materials, or empty for material 0
    size_t memory_bytes() const {
        return (vertices.size() + normals.size() + uvs.size()) * sizeof(float) +
               (triangles.size() + material_ids.size()) * sizeof(uint32_t);
    }
};

enum class InstanceKind { cloud, mesh };

struct Instance {
    InstanceKind kind;
    uint32_t prototype;  // index into the scene's clouds or meshes
    Affine object_to_world;
    Affine world_to_object;
    // Lit splats: each Gaussian's radiance is scaled by how much of the scene's light reaches its centre past
    // the meshes (computed when the scene is prepared). Empty when the instance is not lit.
    bool lit = false;
    std::vector<float> light_factors;
};

struct BoundSettings {
    float alpha_min;
    float bound_scale;
    bool operator==(const BoundSettings& o) const { return alpha_min == o.alpha_min && bound_scale == o.bound_scale; }
};

class Scene {
public:
    uint32_t add_cloud(std::shared_ptr<const GaussianSet> cloud);
    uint32_t add_mesh(std::shared_ptr<const Mesh> mesh);
    // matrix: row-major 3x4 object-to-world; must be invertible and keep the prototype within reach (else
    // std::invalid_argument).
    uint32_t add_instance(InstanceKind kind, uint32_t prototype, const float* matrix, bool lit = false);
    // Moves an instance (matrix as in add_instance): a prepared scene then rebuilds only its top-level BVH.
    void set_instance_matrix(uint32_t instance, const float* matrix);

    // Builds the BVH unless it is current for these bounds.
    void prepare(const BoundSettings& bounds);
    bool prepared_for(const BoundSettings& bounds) const { return bvh_ && built_for_ == bounds && !moved_; }
    // The next BVH built fast rather than well (Bvh's quick_build).
    void set_quick_build(bool quick) { quick_build_ = quick; }
    bool quick_build() const { return quick_build_; }
    const Bvh& bvh() const { return *bvh_; }

    uint32_t add_material(const Material& material) { materials_.push_back(material); return uint32_t(materials_.size() - 1); }
    uint32_t add_texture(Texture texture) { textures_.push_back(std::move(texture)); return uint32_t(textures_.size() - 1); }
    void add_light(const Light& light) {
        lights_.push_back(light);
        bvh_.reset();  // lit splats see the new light
    }
    void set_world(World world) { world_ = std::move(world); }

    const Instance& instance(uint32_t i) const { return instances_[i]; }
    const GaussianSet& cloud(uint32_t prototype) const { return *clouds_[prototype]; }
    const Mesh& mesh(uint32_t prototype) const { return *meshes_[prototype]; }
    // Material 0 when the scene has none: Blender's default grey.
    const Material& material(uint32_t id) const { return id < materials_.size() ? materials_[id] : default_material_; }
    size_t material_count() const { return materials_.size(); }
    const Texture& texture(uint32_t id) const { return textures_[id]; }
    size_t texture_count() const { return textures_.size(); }
    const std::vector<Light>& lights() const { return lights_; }
    const World& world() const { return world_; }
    bool has_surfaces() const { return !meshes_.empty(); }
    // Whether some material lets light through its alpha (shadow rays then need more than an occlusion test).
    bool has_cutout_materials() const {
        for (const Material& m : materials_)
            if (m.alpha < 1) return true;
        return false;
    }
    size_t instance_count() const { return instances_.size(); }
    size_t gaussian_count() const;   // stored, each cloud counted once however often it is instanced
    size_t memory_bytes() const;     // stored data, each prototype counted once

private:
    void compute_light_factors(Instance& instance) const;
    // A box around everything a prototype may put in the BVH, in its object space (empty for no geometry).
    Box prototype_reach(InstanceKind kind, uint32_t prototype) const;
    // Sets the instance's matrices from a row-major 3x4 matrix, refusing (std::invalid_argument, nothing changed)
    // one that is not invertible or puts the prototype beyond what the ray tracer can hold.
    void place(Instance& instance, const float* matrix) const;

    std::vector<std::shared_ptr<const GaussianSet>> clouds_;
    std::vector<std::shared_ptr<const Mesh>> meshes_;
    std::vector<Instance> instances_;
    std::vector<Material> materials_;
    std::vector<Texture> textures_;
    std::vector<Light> lights_;
    World world_;
    Material default_material_;
    std::unique_ptr<Bvh> bvh_;
    BoundSettings built_for_{-1, -1};
    bool quick_build_ = false;
    bool moved_ = false;  // instances moved since the BVH's top level was built
};

}  // namespace splatray
