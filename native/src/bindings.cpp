// Python bindings of the core: arrays cross as numpy views; long calls release the GIL.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/array.h>
#include <nanobind/stl/string.h>

#include <array>
#include <limits>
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

using AnyArray = nb::ndarray<nb::c_contig, nb::device::cpu>;

// The film of the named outputs in `outputs` ({name: (h, w[, channels]) array}), each checked against the table.
Film make_film(const nb::dict& outputs, const CameraDesc& camera) {
    Film film;
    for (auto [key, value] : outputs) {
        const std::string name = nb::cast<std::string>(key);
        int index = 0;
        while (index < kOutputCount && name != kOutputs[index].name) ++index;
        if (index == kOutputCount) {
            std::string known;
            for (const OutputInfo& output : kOutputs) known += std::string(known.empty() ? "" : ", ") + output.name;
            throw std::invalid_argument("unknown output '" + name + "' (known: " + known + ")");
        }
        const OutputInfo& output = kOutputs[index];
        AnyArray array = nb::cast<AnyArray>(value);
        const bool integer = output.reduction == Reduction::sum;
        const bool dtype_ok = integer ? array.dtype() == nb::dtype<int32_t>() : array.dtype() == nb::dtype<float>();
        const bool shape_ok = array.shape(0) == size_t(camera.height) && array.shape(1) == size_t(camera.width) &&
                              (output.channels == 1 ? array.ndim() == 2
                                                    : array.ndim() == 3 && array.shape(2) == size_t(output.channels));
        if (!dtype_ok || !shape_ok || array.ndim() < 2)
            throw std::invalid_argument("output '" + name + "' must be a C-contiguous " +
                                        (integer ? "int32" : "float32") + " array of (height, width" +
                                        (output.channels == 1 ? "" : ", " + std::to_string(output.channels)) +
                                        ") = the camera's resolution");
        film.buffers[index] = array.data();
    }
    return film;
}

nb::dict render_tiles_py(Scene& scene, const CameraDesc& camera, const RenderSettings& settings, nb::dict outputs,
                         int tile_begin, int tile_end, RenderControl* control) {
    validate(camera);
    const Film film = make_film(outputs, camera);
    if (tile_begin < 0 || tile_end > tile_count(camera) || tile_begin > tile_end)
        throw std::out_of_range("tile range outside the image");
    validate(settings);
    if (!scene.prepared_for(BoundSettings{settings.alpha_min, settings.bound_scale}))
        throw std::logic_error("Scene.prepare() was not called for these bound settings");
    RenderStats stats;
    {
        nb::gil_scoped_release release;
        stats = render_tiles(scene, camera, settings, film, tile_begin, tile_end, control);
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

    m.attr("MAX_COORDINATE") = kMaxCoordinate;
    m.def(
        "traceable",
        [](Floats3 means, Floats3 scales, CArray<bool, -1> out) {
            check_rows(means.shape(0), scales.shape(0), "scales");
            check_rows(means.shape(0), out.shape(0), "out");
            for (size_t i = 0; i < means.shape(0); ++i)
                out(i) = traceable(Vec3(means.data() + 3 * i), Vec3(scales.data() + 3 * i));
        },
        "means"_a, "scales"_a, "out"_a,
        "Writes into out (n,) whether each Gaussian lies within the ray tracer's reach (GaussianSet refuses the "
        "others).");

    nb::class_<GaussianSet>(m, "GaussianSet")
        .def("__init__", &init_gaussian_set, "means"_a, "scales"_a, "rotations"_a, "opacities"_a, "sh"_a,
             "spatial_order"_a = true)
        .def("__len__", &GaussianSet::size)
        .def_prop_ro("sh_degree", &GaussianSet::sh_degree)
        .def_prop_rw("display_referred", &GaussianSet::display_referred, &GaussianSet::set_display_referred,
                     "True: sRGB-encoded colours (decoded per ray segment); False: scene-linear")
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
            for (size_t i = 0; i < n; ++i)
                if (!within_reach(Vec3(&mesh->vertices[3 * i])))
                    throw std::invalid_argument("vertices: vertex " + std::to_string(i) +
                                                " is not finite or lies beyond +-1e18, which the ray tracer cannot hold");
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
        .def_prop_rw("quick_build", &Scene::quick_build, &Scene::set_quick_build)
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
        .def("set_rays", [](CameraDesc& c, CArray<const float, -1, 8> rays) {
            if (rays.shape(0) != size_t(c.width) * size_t(c.height))
                throw std::invalid_argument("camera: the rays must number width x height");
            c.rays = rays.data();
        }, "rays"_a, nb::keep_alive<1, 2>(),
             "Pixel (x, y) traces rays[y * width + x]: origin, unit direction, tnear, tfar (kept alive with it).")
        .def_prop_ro("tile_count", [](const CameraDesc& c) { return tile_count(c); })
        .def("validate", [](const CameraDesc& c) { validate(c); },
             "Raises ValueError for a camera out of range or whose rays the ray tracer cannot take.");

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

    // Each enum from its members' list (SPLATRAY_METHODS and the like), so that a new member needs no edit here.
#define SPLATRAY_BIND_ENUM(Enum, name, MEMBERS) \
    {                                            \
        using Bound = Enum;                      \
        nb::enum_<Bound> bound(m, name);         \
        MEMBERS(SPLATRAY_BIND_MEMBER)            \
    }
#define SPLATRAY_BIND_MEMBER(member) bound.value(#member, Bound::member);
    SPLATRAY_BIND_ENUM(LightKind, "LightKind", SPLATRAY_LIGHT_KINDS)
    SPLATRAY_BIND_ENUM(AreaShape, "AreaShape", SPLATRAY_AREA_SHAPES)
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

    SPLATRAY_BIND_ENUM(Method, "Method", SPLATRAY_METHODS)
    SPLATRAY_BIND_ENUM(ShView, "ShView", SPLATRAY_SH_VIEWS)
#undef SPLATRAY_BIND_MEMBER
#undef SPLATRAY_BIND_ENUM

    nb::class_<RenderSettings> settings(m, "RenderSettings");
    settings.def(nb::init<>());
    nb::list settings_table;
#define SPLATRAY_BIND_SETTING(type, name, default_value, minimum, maximum, label, description) \
    settings.def_rw(#name, &RenderSettings::name);                                            \
    settings_table.append(nb::make_tuple(#name, type(default_value), minimum, maximum, label, description));
    SPLATRAY_RENDER_SETTINGS(SPLATRAY_BIND_SETTING)
#undef SPLATRAY_BIND_SETTING
    m.attr("RENDER_SETTINGS") = nb::tuple(settings_table);
    m.def("validate_settings", [](const RenderSettings& s) { validate(s); }, "settings"_a,
          "Raises ValueError naming the first setting outside its range (RENDER_SETTINGS) or a pair out of order.");

    // (name, channels, dtype, value of a pixel without samples, description) of each output.
    constexpr float kEmptyDepth = std::numeric_limits<float>::infinity();
    nb::list outputs_table;
    for (const OutputInfo& output : kOutputs)
        outputs_table.append(nb::make_tuple(output.name, output.channels,
                                            output.reduction == Reduction::sum ? "int32" : "float32",
                                            output.reduction == Reduction::weighted_mean ? kEmptyDepth : 0.0f,
                                            output.description));
    m.attr("OUTPUTS") = nb::tuple(outputs_table);
    nb::class_<RenderControl>(m, "RenderControl")
        .def(nb::init<>())
        .def("cancel", [](RenderControl& c) { c.cancelled = true; }, "Stops the render at its next block of pixels.")
        .def_prop_ro("cancelled", [](const RenderControl& c) { return c.cancelled.load(); })
        .def_prop_ro("progress", &RenderControl::progress, "The fraction of the pixels done.");
    m.def("render_tiles", &render_tiles_py, "scene"_a, "camera"_a, "settings"_a, "outputs"_a, "tile_begin"_a,
          "tile_end"_a, "control"_a = nb::none(),
          "Renders tiles into the named outputs ({name: array}, OUTPUTS) asked for; returns stats. `control` (a "
          "RenderControl, from another thread) cancels and tracks it.");

    bind_train(m);
}
