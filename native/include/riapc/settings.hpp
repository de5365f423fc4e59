// The controller settings as C++ reads them: riapc/control/settings.py (ControllerSettings), one
// field per member, same names and units.  Python writes them as plain text
// (riapc.control.native.settings_text): one "name value..." line per field, then "end"; the
// native FMU (issue 13) reads the same text from its resources/ folder.
#pragma once

#include <istream>
#include <stdexcept>
#include <string>
#include <vector>

#include "riapc/linearizer.hpp"

namespace riapc {

/// A settings text that cannot be read, or a value outside its domain; the message names the field.
struct SettingsFormatError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

/// The four controllers of the perturbation family (controllers.py, Controller(name, ...)).
enum class Kind { lq, lq_robust, iapc, riapc };
Kind parse_kind(const std::string& name);  // throws SettingsFormatError

struct Settings {
  double sample_time = 0.001;            // h [s]
  std::vector<double> state_weight;      // diag(V), stacked [q; v] (2n)
  std::vector<double> input_weight;      // diag(W) (n)
  double ml_state_factor = 0.1;          // V' = factor V
  double ml_input_factor = 1.0e4;        // W' = factor W
  std::vector<double> tau_max;           // tau_M (n) [N m]
  std::vector<double> dq_max;            // x~max (n) [rad]
  int horizon = 10;                      // n_c [samples]
  double epsilon = 1.0;                  // boundary layer of (12)
  std::vector<double> robust_weight;     // diag(Q) of z = D^T Q xi (2n)
  bool robust_surface_riccati = false;   // robust_surface: "paper" (false) or "riccati"
  double gamma = 1.0;                    // learning rate of (13)
  std::vector<double> adapt_state_weight;  // diag(Q_ad) (2n)
  std::vector<double> adapt_input_weight;  // diag(R_ad) (n)
  double rho_start = 0.0;                // rho_0 [N m]
  bool rho_per_second = true;            // rho_sensitivity: "per_second" (true) or "discrete"
  bool rho_cost_feedback = true;         // rho_cost_torque: "feedback" (true) or "robust"
  bool robust_in_constraints = true;
  int relinearize_every = 1;             // [steps]
  Discretization discretization = Discretization::euler;
  bool lookahead = true;
  double gain_tolerance = 1.0e-9;        // relative Frobenius DARE residual guard
  int newton_max_iter = 6;               // newton_max_iterations: warm Newton steps per update at most
  bool linearization_reference = false;  // linearization: "state" (false) or "reference" (schedule_impl.hpp)

  int n() const { return static_cast<int>(tau_max.size()); }
  /// Sizes and domains (ControllerSettings validated them already; the FMU relies on this).
  void validate() const;
};

/// Read settings written by riapc.control.native.settings_text (throws SettingsFormatError).
Settings read_settings(std::istream& in);
Settings read_settings_text(const std::string& text);

}  // namespace riapc
