// What a native FMU reads from its resources/ folder at fmi2Instantiate (written by
// riapc/fmi/native_build.py; formats in docs/native_fmu.md).  No Python anywhere.
//
//   variables.txt   the interface table (riapc.fmi.interfaces), one scalar per line: value
//                   reference, name, type, causality, variability, feeds, element, start, range,
//                   unit, choices (an enumeration: name=value items); format 2 (FMI 2.0 FMUs) or
//                   3 (FMI 3.0 FMUs: the scalar's index, then the FMI 3.0 value reference of its
//                   array last, and the value references of `time` and `n_joints`).  The C++ never hard-codes a value reference: it finds each
//                   variable by its `feeds` key (the table's routing: "step.q", "settings.horizon").
//   model.txt       the arm (riapc.control.native.model_text of the pin.Model)
//   settings.txt    ControllerSettings() (riapc.control.native.settings_text), controller only
//   reference.txt   the built-in reference sampled at h: q, qd, qdd, tau_N per row, controller only
//   plant.txt       the plant's constants (friction table, Coulomb band, limits), plant only
//
// Every reader throws ResourceError with the file, the line and the field.
#pragma once

#include <map>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "riapc/controller.hpp"

namespace riapc_fmu {

struct ResourceError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

enum class Type { Real, Integer, Boolean, String };
enum class Causality { input, output, parameter };

/// One scalar of the interface table.
struct ScalarVar {
  unsigned vr = 0;
  std::string name;      // "tau_max[2]"
  std::string base;      // "tau_max"
  Type type = Type::Real;
  Causality causality = Causality::input;
  std::string variability;  // "fixed", "discrete", "continuous"
  std::string feeds;     // "settings.tau_max"
  int element = -1;      // 0-based element of a vector, -1 for a scalar
  // start value (by type)
  double start_real = 0.0;
  int start_int = 0;
  bool start_bool = false;
  std::string start_string;
  bool has_low = false, has_high = false, low_open = false;
  double low = 0.0, high = 0.0;
  std::string unit;      // "" when none
  std::vector<std::string> choices;  // String or Integer choices (as text); empty when none
  // An enumeration (an Integer with `name=value` choices): its items in table order; empty when not one.
  std::vector<std::pair<std::string, int>> items;
  int slot = 0;          // index into the value store of its type
  unsigned vr3 = 0;      // format 3: the FMI 3.0 value reference of the (array) variable it is an element of
};

/// resources/variables.txt.
struct VariableMap {
  std::string model;     // modelIdentifier
  std::string kind;      // "controller" or "plant"
  std::string guid;      // FMI 3.0: the instantiationToken
  int fmi = 2;           // the FMI version the file is for: 2 (format 2) or 3 (format 3)
  int joints = 0;
  unsigned time_vr = 0, n_joints_vr = 0;   // format 3: the FMI 3.0 value references of `time`, `n_joints`
  std::map<unsigned, std::vector<int>> by_vr3;  // format 3: vr3 -> its scalars (indices into vars), element order
  std::vector<ScalarVar> vars;             // value-reference order
  std::map<unsigned, int> by_vr;           // vr -> index into vars
  int count[4] = {0, 0, 0, 0};             // scalars per Type

  /// The scalars fed by `feeds`, in element order; throws ResourceError when there is none.
  std::vector<const ScalarVar*> feed(const std::string& feeds) const;
  /// Same, empty when there is none.
  std::vector<const ScalarVar*> feed_opt(const std::string& feeds) const;
  /// The scalars of a base name ("q" -> q[1..n]).
  std::vector<const ScalarVar*> base(const std::string& base_name) const;
};

VariableMap read_variables(const std::string& path);

/// The plant's constants (resources/plant.txt): riapc.model.plant / riapc.model.robots.
struct PlantConstants {
  double coulomb_band = 1e-2;        // PlantSettings.coulomb_band [rad/s]
  long max_substeps = 10000;         // plant.MAX_SUBSTEPS
  double max_step = 10.0;            // plant.MAX_STEP [s]
  double scale_min = 1e-3, scale_max = 1e3;  // robots.SCALE_RANGE
  double payload_mass_max = 1e4;     // robots.PAYLOAD_MASS_MAX [kg]
  double payload_offset_max = 10.0;  // robots.PAYLOAD_OFFSET_MAX [m]
  std::string payload_frame = "ee";
  bool has_friction = false;         // the arm's friction table (robots.PUMA560_FRICTION)
  std::vector<double> viscous, coulomb_pos, coulomb_neg;
};

PlantConstants read_plant_constants(const std::string& path, int n);

/// The built-in reference with its accelerations (the core's Reference has q, qd, tau).
struct ReferenceFile {
  std::shared_ptr<riapc::Reference> ref;
  std::vector<double> qdd;  // (N, n) row-major [rad/s^2]
};

ReferenceFile read_reference(const std::string& path);

/// Whole file as a string; throws ResourceError naming the file when it cannot be read.
std::string read_file(const std::string& path);

/// FMI 3.0's resourcePath (a plain path, with a trailing separator) -> folder path without it.
std::string plain_path(const char* path);

/// fmuResourceLocation (a file: URI, or a plain path) -> folder path without a trailing '/'.
std::string uri_to_path(const char* uri);

/// Shortest text that reads back to the same double (Python's repr for finite values).
std::string repr(double x);

}  // namespace riapc_fmu
