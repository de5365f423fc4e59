// Internal to the resource readers (resources.cpp, resources_data.cpp): how a message names a
// resource file, and the one tokenizer over a whole file.
#pragma once

#include <string>

#include "resources.hpp"
#include "riapc/text_reader.hpp"

namespace riapc_fmu {
namespace detail {

/// How messages name a resource file: "resources/<file>" (the folder is the host's text; it is
/// named once, clipped, by create_checked).
inline std::string display_name(const std::string& path) {
  const auto slash = path.find_last_of("/\\");
  return "resources/" + (slash == std::string::npos ? path : path.substr(slash + 1));
}

/// The one tokenizer (riapc/text_reader.hpp) over a whole resource file.
struct Lines : riapc::TextReader<ResourceError> {
  explicit Lines(const std::string& path) : riapc::TextReader<ResourceError>(read_file(path), display_name(path)) {}
};

}  // namespace detail
}  // namespace riapc_fmu
