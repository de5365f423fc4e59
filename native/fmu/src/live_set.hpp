// The live instances of one FMI API in a binary (fmi2_api.cpp and fmi3_api.cpp each hold one): an
// instance handle is looked up by its pointer value before it is used, so a NULL, freed or garbage
// pointer, an instance of the other FMU (both binaries are often loaded in one process) or one made
// through the other FMI API is refused without being dereferenced.
#pragma once

#include <mutex>
#include <set>

namespace riapc_fmu {

/// Thread-safe set of handed-out instance pointers.  `of<Api>()` gives each API its own set, never
/// destroyed (no static destructor at exit or dlclose while a host still frees instances).
class LiveSet {
 public:
  template <class Api>
  static LiveSet& of() {
    static auto* s = new LiveSet;
    return *s;
  }
  void insert(const void* p) {
    std::lock_guard<std::mutex> lock(m_);
    s_.insert(p);
  }
  /// true when `p` was live (and is now removed); false for NULL, unknown or already freed.
  bool erase(const void* p) {
    std::lock_guard<std::mutex> lock(m_);
    return p != nullptr && s_.erase(p) != 0;
  }
  bool contains(const void* p) const {
    std::lock_guard<std::mutex> lock(m_);
    return p != nullptr && s_.count(p) != 0;
  }

 private:
  mutable std::mutex m_;
  std::set<const void*> s_;
};

}  // namespace riapc_fmu
