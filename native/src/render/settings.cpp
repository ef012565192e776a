#include "render/settings.h"

#include <cmath>
#include <sstream>
#include <stdexcept>
#include <type_traits>

namespace splatray {
namespace {

template <typename T>
void check_range(const char* name, T value, double minimum, double maximum) {
    if constexpr (!std::is_enum_v<T>) {
        // The bounds as the field stores them, so that a float field accepts its own rounding of 0.999.
        const auto stored = [](double bound) { return std::isinf(bound) ? bound : double(T(bound)); };
        const double v = double(value);
        if (!(v >= stored(minimum) && v <= stored(maximum))) {  // false for NaN too
            std::ostringstream message;
            message << name << " must be in [" << minimum << ", " << maximum << "], got " << v;
            throw std::invalid_argument(message.str());
        }
    }
}

void check_order(const char* low_name, float low, const char* high_name, float high) {
    if (!(low <= high)) {
        std::ostringstream message;
        message << "need " << low_name << " <= " << high_name << ", got " << low << " and " << high;
        throw std::invalid_argument(message.str());
    }
}

}  // namespace

void validate(const RenderSettings& settings) {
#define SPLATRAY_CHECK_SETTING(type, name, default_value, minimum, maximum, label, description) \
    check_range(#name, settings.name, minimum, maximum);
    SPLATRAY_RENDER_SETTINGS(SPLATRAY_CHECK_SETTING)
#undef SPLATRAY_CHECK_SETTING
    check_order("alpha_min", settings.alpha_min, "alpha_max", settings.alpha_max);
    check_order("volume_step_min", settings.volume_step_min, "volume_step_max", settings.volume_step_max);
}

}  // namespace splatray
