// Python bindings of the training core (backward passes); called from the module definition in bindings.cpp.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <stdexcept>
#include <string>

#include "train/backward.h"

namespace nb = nanobind;
using namespace nb::literals;

namespace splatray {
namespace {

template <typename T, ssize_t... Shape>
using CArray = nb::ndarray<T, nb::shape<Shape...>, nb::c_contig, nb::device::cpu>;

void check_shape(size_t expected, size_t actual, const char* field, const char* what) {
    if (actual != expected)
        throw std::invalid_argument(std::string(field) + ": " + what + " is " + std::to_string(actual) +
                                    ", expected " + std::to_string(expected));
}

// The scene must hold the differentiated cloud as its only cloud prototype (instanced any number of times).
void check_scene(const Scene& scene, size_t count, const RenderSettings& settings) {
    if (!scene.prepared_for(BoundSettings{settings.alpha_min, settings.bound_scale}))
        throw std::logic_error("Scene.prepare() was not called for these bound settings");
    if (scene.gaussian_count() != count)
        throw std::invalid_argument("the scene's Gaussians (" + std::to_string(scene.gaussian_count()) +
                                    ") are not the trained cloud's (" + std::to_string(count) + ")");
    for (size_t i = 0; i < scene.instance_count(); ++i) {
        const Instance& instance = scene.instance(uint32_t(i));
        if (instance.kind != InstanceKind::cloud) continue;
        if (instance.prototype != 0) throw std::invalid_argument("backward: the scene must hold one cloud prototype");
        // Gradients go to the hits' storage positions.
        if (scene.cloud(0).spatially_ordered())
            throw std::invalid_argument("backward: the scene's cloud must keep the parameters' order "
                                        "(add_cloud(..., spatial_order=False))");
    }
    if (settings.sh_view != ShView::ray) throw std::invalid_argument("backward: only sh_view 'ray' is differentiable");
    if (settings.spp != 1) throw std::invalid_argument("backward: spp must be 1");
    if (settings.method != Method::kbuffer && settings.method != Method::volume)
        throw std::invalid_argument("backward: only the kbuffer and volume methods are differentiable");
    if (settings.k < 1) throw std::invalid_argument("backward: k must be at least 1");
}

void backward_py(const Scene& scene, const CameraDesc& camera, const RenderSettings& settings,
                 CArray<const float, -1, 3> means, CArray<const float, -1, 3> log_scales,
                 CArray<const float, -1, 4> rotations, CArray<const float, -1> opacity_logits,
                 CArray<const float, -1, -1, 3> sh, CArray<const float, -1, -1, 4> rgba,
                 CArray<const float, -1, -1, 4> d_rgba, CArray<float, -1, 3> d_means, CArray<float, -1, 3> d_log_scales,
                 CArray<float, -1, 4> d_rotations, CArray<float, -1> d_opacity_logits, CArray<float, -1, -1, 3> d_sh,
                 CArray<float, -1> weights) {
    const size_t n = means.shape(0);
    for (auto [rows, field] : {std::pair{log_scales.shape(0), "log_scales"}, {rotations.shape(0), "rotations"},
                               {opacity_logits.shape(0), "opacity_logits"}, {sh.shape(0), "sh"},
                               {d_means.shape(0), "d_means"}, {d_log_scales.shape(0), "d_log_scales"},
                               {d_rotations.shape(0), "d_rotations"}, {d_opacity_logits.shape(0), "d_opacity_logits"},
                               {d_sh.shape(0), "d_sh"}, {weights.shape(0), "weights"}})
        check_shape(n, rows, field, "row count");
    check_shape(sh.shape(1), d_sh.shape(1), "d_sh", "coefficient count");
    int degree = 0;
    while ((degree + 1) * (degree + 1) < int(sh.shape(1))) ++degree;
    if ((degree + 1) * (degree + 1) != int(sh.shape(1)) || degree > 3)
        throw std::invalid_argument("sh must hold (degree+1)^2 coefficients for a degree 0..3");
    for (size_t axis = 0; axis < 2; ++axis) {
        const size_t expected = axis == 0 ? size_t(camera.height) : size_t(camera.width);
        check_shape(expected, rgba.shape(axis), "rgba", "image size");
        check_shape(expected, d_rgba.shape(axis), "d_rgba", "image size");
    }
    check_scene(scene, n, settings);
    const TrainableCloud cloud{n, degree, means.data(), log_scales.data(), rotations.data(), opacity_logits.data(),
                               sh.data()};
    const CloudGradients out{d_means.data(), d_log_scales.data(), d_rotations.data(), d_opacity_logits.data(),
                             d_sh.data(), weights.data()};
    nb::gil_scoped_release release;
    const PixelGradients pixels{rgba.data(), d_rgba.data()};
    if (settings.method == Method::volume)
        backward_volume(scene, cloud, camera, settings, pixels, out);
    else
        backward_kbuffer(scene, cloud, camera, settings, pixels, out);
}

}  // namespace
}  // namespace splatray

void bind_train(nb::module_& m) {
    m.def("backward", &splatray::backward_py, "scene"_a, "camera"_a, "settings"_a, "means"_a,
          "log_scales"_a, "rotations"_a, "opacity_logits"_a, "sh"_a, "rgba"_a, "d_rgba"_a, "d_means"_a,
          "d_log_scales"_a, "d_rotations"_a, "d_opacity_logits"_a, "d_sh"_a, "weights"_a,
          "Gradients of a one-sample kbuffer or volume render (settings.method) of cloud prototype 0 for "
          "dLoss/dRGBA, written into the d_* arrays; weights: each Gaussian's summed compositing weight.");
    m.attr("DENSITY_OPACITY_MAX") = splatray::kDensityOpacityMax;
}
