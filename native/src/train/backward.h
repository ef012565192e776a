// Backward passes of the kbuffer and volume renders: loss gradients on pixels in, gradients on the Gaussians'
// parameters out.
//
// Nothing is kept from the forward render but its image: each ray's traversal (kbuffer) or march (volume) is
// replayed, and its hits or steps are differentiated front to back from the final colour and transmittance (as
// 3DGRT does). The models are exactly the ones of docs/rendering_model.md; docs/training.md derives the
// gradients. train/gradients.h holds what the two passes share.
#pragma once

#include <cstddef>
#include <cstdint>

#include "render/camera.h"
#include "render/settings.h"
#include "scene/scene.h"

namespace splatray {

// The optimiser's parameters of one cloud, in their unconstrained encodings, structure of arrays.
struct TrainableCloud {
    size_t count = 0;
    int sh_degree = 0;
    const float* means = nullptr;           // (n,3)
    const float* log_scales = nullptr;      // (n,3)
    const float* rotations = nullptr;       // (n,4) w,x,y,z, not necessarily unit
    const float* opacity_logits = nullptr;  // (n)
    const float* sh = nullptr;              // (n,K,3)
};

// Caller-owned outputs, shaped as the parameters, overwritten. `weights` (n) is each Gaussian's summed
// compositing weight over the image's rays (T·alpha per hit; per volume step T (1 − e^−x) τ / x, its share of
// what the step absorbs): zero for a Gaussian this view never composited.
struct CloudGradients {
    float* means;
    float* log_scales;
    float* rotations;
    float* opacity_logits;
    float* sh;
    float* weights;
};

// Per pixel (h,w,4), row-major from the top-left: the forward render's premultiplied RGBA and dLoss/dRGBA.
struct PixelGradients {
    const float* rgba;
    const float* d_rgba;
};

// Differentiates the render of `camera` (one ray per pixel centre) with respect to cloud prototype 0 of the
// scene, which must have been built from `cloud` and prepared for `settings`. Needs sh_view == ray.
void backward_kbuffer(const Scene& scene, const TrainableCloud& cloud, const CameraDesc& camera,
                      const RenderSettings& settings, PixelGradients pixels, CloudGradients out);
// The same for the volume method (the opacity logits act through the density, docs/training.md).
void backward_volume(const Scene& scene, const TrainableCloud& cloud, const CameraDesc& camera,
                     const RenderSettings& settings, PixelGradients pixels, CloudGradients out);

}  // namespace splatray
