// The per-size factories (each in its own translation unit: controller_n6.cpp, controller_dynamic.cpp).
#pragma once

#include <memory>

#include "riapc/controller.hpp"

namespace riapc {
namespace impl {
std::unique_ptr<Controller> make6(Kind, std::shared_ptr<Linearizer>, const Settings&, std::shared_ptr<const Reference>,
                                  std::shared_ptr<const Schedule>, int threads);
std::unique_ptr<Controller> make_dynamic(Kind, std::shared_ptr<Linearizer>, const Settings&,
                                         std::shared_ptr<const Reference>, std::shared_ptr<const Schedule>, int threads);
}  // namespace impl
}  // namespace riapc
