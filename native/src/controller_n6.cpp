// The fixed-size instantiation for 6 joints (PUMA-560, UR5): 12x12 stack matrices.
#include "controller_impl.hpp"

namespace riapc {
namespace impl {
std::unique_ptr<Controller> make6(Kind kind, std::shared_ptr<Linearizer> lin, const Settings& s,
                                  std::shared_ptr<const Reference> ref, std::shared_ptr<const Schedule> table,
                                  int threads) {
  return make<6>(kind, std::move(lin), s, std::move(ref), std::move(table), threads);
}
}  // namespace impl
}  // namespace riapc
