// Python bindings of the core: arrays cross as numpy views; long calls release the GIL.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/array.h>
#include <nanobind/stl/string.h>

#include <array>
#include <stdexcept>
#include <string>

#include "render/integrator.h"
#include "scene/scene.h"

namespace nb = nanobind;
using namespace nb::literals;
using namespace splatray;

void bind_train(nb::module_& m);  // train/bindings_train.cpp

namespace {

template <typename T, ssize_t... Shape>
using CArray = nb::ndarray<T, nb::shape<Shape...>, nb::c_contig, nb::device::cpu>;

using Floats = CArray<const float, -1>;
using Floats3 = CArray<const float, -1, 3>;
using Floats4 = CArray<const float, -1, 4>;
using Matrix4 = CArray<const float, 4, 4>;

void check_rows(size_t expected, size_t rows, const char* field) {
    if (rows != expected)
        throw std::invalid_argument(std::string(field) + " has " + std::to_string(rows) + " rows, expected " +
                                    std::to_string(expected));
}

void init_gaussian_set(GaussianSet* self, Floats3 means, Floats3 scales, Floats4 rotations, Floats opacities,
                       CArray<const float, -1, -1, 3> sh, bool spatial_order) {
    const size_t n = means.shape(0);
    check_rows(n, scales.shape(0), "scales");
    check_rows(n, rotations.shape(0), "rotations");
    check_rows(n, opacities.shape(0), "opacities");
    check_rows(n, sh.shape(0), "sh");
    int degree = 0;
    while ((degree + 1) * (degree + 1) < int(sh.shape(1))) ++degree;
    if ((degree + 1) * (degree + 1) != int(sh.shape(1)) || degree > 3)
        throw std::invalid_argument("sh must hold (degree+1)^2 coefficients for a degree 0..3");
    new (self) GaussianSet(n, means.data(), scales.data(), rotations.data(), opacities.data(), sh.data(), degree,
                           spatial_order);
}

template <typename Array>
void check_image(const Array& a, const CameraDesc& camera, size_t channels, const char* name) {
    const bool ok = a.shape(0) == size_t(camera.height) && a.shape(1) == size_t(camera.width) &&
                    (channels == 0 ? a.ndim() == 2 : a.ndim() == 3 && a.shape(2) == channels);
    if (!ok) throw std::invalid_argument(std::string(name) + " buffer does not match the camera resolution");
}

nb::dict render_tiles_py(Scene& scene, const CameraDesc& camera, const RenderSettings& settings,
                         nb::ndarray<float, nb::c_contig, nb::device::cpu> rgba,
                         nb::ndarray<float, nb::c_contig, nb::device::cpu> depth,
                         nb::ndarray<int32_t, nb::c_contig, nb::device::cpu> hits,
                         nb::ndarray<float, nb::c_contig, nb::device::cpu> normal,
                         nb::ndarray<float, nb::c_contig, nb::device::cpu> albedo,
                         nb::ndarray<int32_t, nb::c_contig, nb::device::cpu> samples,
                         nb::ndarray<float, nb::c_contig, nb::device::cpu> gaussian_alpha,
                         nb::ndarray<float, nb::c_contig, nb::device::cpu> surface_coverage, int tile_begin,
                         int tile_end) {
    check_image(rgba, camera, 4, "rgba");
    check_image(depth, camera, 0, "depth");
    check_image(hits, camera, 0, "hits");
    check_image(normal, camera, 3, "normal");
    check_image(albedo, camera, 3, "albedo");
    check_image(samples, camera, 0, "samples");
    check_image(gaussian_alpha, camera, 0, "gaussian_alpha");
    check_image(surface_coverage, camera, 0, "surface_coverage");
    if (tile_begin < 0 || tile_end > tile_count(camera) || tile_begin > tile_end)
        throw std::out_of_range("tile range outside the image");
    if (settings.spp < 1 || settings.k < 1) throw std::invalid_argument("spp and k must be at least 1");
    if (!(settings.volume_step_min > 0 && settings.volume_step_max >= settings.volume_step_min &&
          settings.volume_beta > 0 && settings.volume_slab_steps >= 1 && settings.density_scale >= 0))
        throw std::invalid_argument("volume settings: need volume_step_max >= volume_step_min > 0, volume_beta > 0, "
                                    "volume_slab_steps >= 1, density_scale >= 0");
    if (!scene.prepared_for(BoundSettings{settings.alpha_min, settings.bound_scale}))
        throw std::logic_error("Scene.prepare() was not called for these bound settings");
    RenderStats stats;
    {
        nb::gil_scoped_release release;
        const Film film{rgba.data(), depth.data(), hits.data(), normal.data(), albedo.data(), samples.data(),
                        gaussian_alpha.data(), surface_coverage.data()};
        stats = render_tiles(scene, camera, settings, film, tile_begin, tile_end);
    }
    nb::dict out;
    out["rays"] = stats.rays;
    out["composited"] = stats.composited;
    out["traversals"] = stats.traversals;
    return out;
}

Vec3 vec3(const std::array<float, 3>& a) { return Vec3(a[0], a[1], a[2]); }
std::array<float, 3> array3(Vec3 v) { return {v.x, v.y, v.z}; }

Texture make_texture(CArray<const float, -1, -1, -1> pixels) {
    Texture t;
    t.height = int(pixels.shape(0));
    t.width = int(pixels.shape(1));
    t.channels = int(pixels.shape(2));
    if (t.width < 1 || t.height < 1 || t.channels < 1 || t.channels > 4)
        throw std::invalid_argument("a texture is (height, width, 1..4) float32 pixels");
    t.pixels.assign(pixels.data(), pixels.data() + pixels.size());
    return t;
}

}  // namespace

NB_MODULE(_core, m) {
    m.doc() = "Splatray's native core: Embree BVH of Gaussians and meshes, ray-traced render methods.";
    m.attr("TILE_SIZE") = kTileSize;
    m.attr("EMBREE_VERSION") = SPLATRAY_EMBREE_VERSION;

    m.def(
        "morton_order",
        [](Floats3 points, CArray<uint32_t, -1> order) {
            check_rows(points.shape(0), order.shape(0), "order");
            const std::vector<uint32_t> sorted = morton_order(points.shape(0), points.data());
            std::copy(sorted.begin(), sorted.end(), order.data());
        },
        "points"_a, "order"_a, nb::call_guard<nb::gil_scoped_release>(),
        "Writes into order (n,) the stable order of points (n,3) along a 30-bit Morton curve (GaussianSet's).");

    nb::class_<GaussianSet>(m, "GaussianSet")
        .def("__init__", &init_gaussian_set, "means"_a, "scales"_a, "rotations"_a, "opacities"_a, "sh"_a,
             "spatial_order"_a = true)
        .def("__len__", &GaussianSet::size)
        .def_prop_ro("sh_degree", &GaussianSet::sh_degree)
        .def_prop_ro("memory_bytes", &GaussianSet::memory_bytes);

    nb::class_<Scene>(m, "Scene")
        .def(nb::init<>())
        .def("add_cloud", [](Scene& s, std::shared_ptr<GaussianSet> cloud) { return s.add_cloud(std::move(cloud)); })
        .def("add_mesh", [](Scene& s, Floats3 vertices, CArray<const uint32_t, -1, 3> triangles,
                            std::optional<Floats3> normals, std::optional<CArray<const float, -1, 2>> uvs,
                            std::optional<CArray<const uint32_t, -1>> material_ids) {
            auto mesh = std::make_shared<Mesh>();
            const size_t n = vertices.shape(0), m = triangles.shape(0);
            mesh->vertices.assign(vertices.data(), vertices.data() + vertices.size());
            mesh->triangles.assign(triangles.data(), triangles.data() + triangles.size());
            for (uint32_t index : mesh->triangles)
                if (index >= n) throw std::invalid_argument("triangles: vertex index out of range");
            if (normals) {
                check_rows(n, normals->shape(0), "normals");
                mesh->normals.assign(normals->data(), normals->data() + normals->size());
            }
            if (uvs) {
                check_rows(n, uvs->shape(0), "uvs");
                mesh->uvs.assign(uvs->data(), uvs->data() + uvs->size());
            }
            if (material_ids) {
                check_rows(m, material_ids->shape(0), "material_ids");
                mesh->material_ids.assign(material_ids->data(), material_ids->data() + m);
            }
            return s.add_mesh(std::move(mesh));
        }, "vertices"_a, "triangles"_a, "normals"_a = nb::none(), "uvs"_a = nb::none(), "material_ids"_a = nb::none())
        .def("add_material", &Scene::add_material)
        .def("add_texture", [](Scene& s, CArray<const float, -1, -1, -1> pixels) { return s.add_texture(make_texture(pixels)); })
        .def("add_light", &Scene::add_light)
        .def("set_world_color", [](Scene& s, std::array<float, 3> color) { s.set_world(World(vec3(color))); })
        .def("set_world_image", [](Scene& s, CArray<const float, -1, -1, -1> pixels, float strength) {
            s.set_world(World(make_texture(pixels), strength));
        })
        .def("add_instance", [](Scene& s, const std::string& kind, uint32_t prototype, Matrix4 matrix, bool lit) {
            if (kind != "cloud" && kind != "mesh") throw std::invalid_argument("instance kind must be cloud or mesh");
            return s.add_instance(kind == "cloud" ? InstanceKind::cloud : InstanceKind::mesh, prototype, matrix.data(),
                                  lit);
        }, "kind"_a, "prototype"_a, "matrix"_a, "lit"_a = false)
        .def("set_instance_matrix", [](Scene& s, uint32_t instance, Matrix4 matrix) {
            s.set_instance_matrix(instance, matrix.data());
        }, "instance"_a, "matrix"_a)
        .def("prepare", [](Scene& s, float alpha_min, float bound_scale) {
            nb::gil_scoped_release release;
            s.prepare(BoundSettings{alpha_min, bound_scale});
        }, "alpha_min"_a, "bound_scale"_a, "Builds the BVH unless it is current for these bounds.")
        .def_prop_ro("material_count", &Scene::material_count)
        .def_prop_ro("gaussian_count", &Scene::gaussian_count)
        .def_prop_ro("instance_count", &Scene::instance_count)
        .def_prop_ro("memory_bytes", &Scene::memory_bytes);

    nb::class_<CameraDesc>(m, "Camera")
        .def(nb::init<>())
        .def("set_camera_to_world", [](CameraDesc& c, Matrix4 matrix) {
            for (int r = 0; r < 3; ++r) {
                for (int col = 0; col < 3; ++col) c.camera_to_world.linear.m[r][col] = matrix(r, col);
                c.camera_to_world.translation[r] = matrix(r, 3);
            }
        })
        .def_rw("width", &CameraDesc::width)
        .def_rw("height", &CameraDesc::height)
        .def_rw("orthographic", &CameraDesc::orthographic)
        .def_rw("half_x", &CameraDesc::half_x)
        .def_rw("half_y", &CameraDesc::half_y)
        .def_rw("offset_x", &CameraDesc::offset_x)
        .def_rw("offset_y", &CameraDesc::offset_y)
        .def_rw("aperture_radius", &CameraDesc::aperture_radius)
        .def_rw("focus_distance", &CameraDesc::focus_distance)
        .def_rw("clip_start", &CameraDesc::clip_start)
        .def_rw("clip_end", &CameraDesc::clip_end)
        .def_prop_ro("tile_count", [](const CameraDesc& c) { return tile_count(c); });

#define VEC3_PROPERTY(Class, field) \
    def_prop_rw(#field, [](const Class& o) { return array3(o.field); }, [](Class& o, std::array<float, 3> v) { o.field = vec3(v); })
    nb::class_<Material>(m, "Material")
        .def(nb::init<>())
        .VEC3_PROPERTY(Material, base_color)
        .def_rw("base_color_texture", &Material::base_color_texture)
        .def_rw("metallic", &Material::metallic)
        .def_rw("roughness", &Material::roughness)
        .def_rw("ior", &Material::ior)
        .def_rw("specular", &Material::specular)
        .def_rw("transmission", &Material::transmission)
        .VEC3_PROPERTY(Material, emission)
        .def_rw("alpha", &Material::alpha);

    nb::enum_<LightKind>(m, "LightKind")
        .value("point", LightKind::point).value("spot", LightKind::spot).value("sun", LightKind::sun).value("area", LightKind::area);
    nb::enum_<AreaShape>(m, "AreaShape")
        .value("square", AreaShape::square).value("rectangle", AreaShape::rectangle)
        .value("disk", AreaShape::disk).value("ellipse", AreaShape::ellipse);
    nb::class_<Light>(m, "Light")
        .def(nb::init<>())
        .def_rw("kind", &Light::kind)
        .VEC3_PROPERTY(Light, color)
        .def_rw("power", &Light::power)
        .VEC3_PROPERTY(Light, position)
        .VEC3_PROPERTY(Light, direction)
        .def_rw("radius", &Light::radius)
        .def_rw("spot_size", &Light::spot_size)
        .def_rw("spot_blend", &Light::spot_blend)
        .def_rw("angle", &Light::angle)
        .def_rw("shape", &Light::shape)
        .VEC3_PROPERTY(Light, axis_u)
        .VEC3_PROPERTY(Light, axis_v)
        .def_rw("size_u", &Light::size_u)
        .def_rw("size_v", &Light::size_v);
#undef VEC3_PROPERTY

    nb::enum_<Method>(m, "Method")
        .value("kbuffer", Method::kbuffer).value("exact", Method::exact).value("stochastic", Method::stochastic)
        .value("volume", Method::volume);
    nb::enum_<ShView>(m, "ShView").value("ray", ShView::ray).value("center", ShView::center);

    nb::class_<RenderSettings>(m, "RenderSettings")
        .def(nb::init<>())
        .def_rw("method", &RenderSettings::method)
        .def_rw("k", &RenderSettings::k)
        .def_rw("alpha_min", &RenderSettings::alpha_min)
        .def_rw("alpha_max", &RenderSettings::alpha_max)
        .def_rw("transmittance_min", &RenderSettings::transmittance_min)
        .def_rw("bound_scale", &RenderSettings::bound_scale)
        .def_rw("sh_view", &RenderSettings::sh_view)
        .def_rw("spp", &RenderSettings::spp)
        .def_rw("seed", &RenderSettings::seed)
        .def_rw("threads", &RenderSettings::threads)
        .def_rw("max_bounces", &RenderSettings::max_bounces)
        .def_rw("diffuse_bounces", &RenderSettings::diffuse_bounces)
        .def_rw("glossy_bounces", &RenderSettings::glossy_bounces)
        .def_rw("transmission_bounces", &RenderSettings::transmission_bounces)
        .def_rw("transparent_bounces", &RenderSettings::transparent_bounces)
        .def_rw("russian_roulette_after", &RenderSettings::russian_roulette_after)
        .def_rw("transparent_background", &RenderSettings::transparent_background)
        .def_rw("adaptive_threshold", &RenderSettings::adaptive_threshold)
        .def_rw("adaptive_min_samples", &RenderSettings::adaptive_min_samples)
        .def_rw("density_scale", &RenderSettings::density_scale)
        .def_rw("volume_step_min", &RenderSettings::volume_step_min)
        .def_rw("volume_step_max", &RenderSettings::volume_step_max)
        .def_rw("volume_beta", &RenderSettings::volume_beta)
        .def_rw("volume_slab_steps", &RenderSettings::volume_slab_steps)
        .def_rw("volume_adaptive_step", &RenderSettings::volume_adaptive_step)
        .def_rw("volume_skip_empty", &RenderSettings::volume_skip_empty);

    m.def("render_tiles", &render_tiles_py, "scene"_a, "camera"_a, "settings"_a, "rgba"_a, "depth"_a, "hits"_a,
          "normal"_a, "albedo"_a, "samples"_a, "gaussian_alpha"_a, "surface_coverage"_a, "tile_begin"_a, "tile_end"_a);

    bind_train(m);
}
