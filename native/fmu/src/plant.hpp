// The "true" robot of the native plant FMU: riapc/model/plant.py (class Plant) and
// riapc/model/robots.py (perturbed) in C++, operation for operation, so that the native plant
// follows the Python one to round-off (the same Pinocchio ABA from libpinocchio_default.so, the
// same RK4 stages in the same order, the same saturation, friction with its Coulomb band and
// disturbance timing).  Read it next to plant.py: each block names the Python lines it mirrors.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "resources.hpp"

namespace pinocchio {
template <typename, int, template <typename, int> class>
struct ModelTpl;
template <typename, int>
struct JointCollectionDefaultTpl;
}  // namespace pinocchio

namespace riapc_fmu {

using Model = pinocchio::ModelTpl<double, 0, pinocchio::JointCollectionDefaultTpl>;

/// plant.DISTURBANCE_KINDS
enum class DisturbanceKind { position_jump, sensor_offset, torque_pulse, velocity_kick };
/// "position_jump" -> kind; false when unknown.
bool parse_disturbance_kind(const std::string& s, DisturbanceKind& out);

/// plant.Disturbance
struct Disturbance {
  double time = 0.0;  // [s]
  DisturbanceKind kind = DisturbanceKind::position_jump;
  std::vector<double> size;  // (n) [rad], [rad/s] or [N m]
  double duration = 0.0;     // [s]
};

/// plant.PlantState: restoring it reproduces a run to the bit.
struct PlantState {
  double t = 0.0;
  Eigen::VectorXd q, v, tau_applied;
  std::vector<char> fired;
  bool saturated = false;
};

/// What plant.PlantSettings holds.
struct PlantConfig {
  std::vector<double> tau_max;  // (n) [N m]
  bool friction = false;        // the arm's friction table from PlantConstants
  int substeps = 1;
  std::vector<Disturbance> disturbances;
};

/// robots.perturbed: a perturbed copy (mass/inertia/length scales, payload at payload_frame).
/// Throws std::runtime_error naming the argument (robots.perturbed's checks and words).
std::shared_ptr<Model> perturbed(const Model& model, double mass_scale, double length_scale, double payload_mass,
                                 const double payload_offset[3], const PlantConstants& c);

/// The arm of riapc.control.native.model_text (riapc::read_model_text); throws riapc::ModelFormatError.
std::shared_ptr<Model> model_from_text(const std::string& text);
int model_nv(const Model& m);
int model_nq(const Model& m);

class Plant {
 public:
  /// plant.Plant(model, settings, q0, v0); throws std::runtime_error naming the setting.
  Plant(std::shared_ptr<const Model> model, const PlantConfig& config, const PlantConstants& constants,
        const double* q0, const double* v0);
  ~Plant();
  Plant(const Plant&) = delete;
  Plant& operator=(const Plant&) = delete;

  int n() const { return n_; }
  void reset();  // t = 0, q0, v0, nothing fired
  /// plant.Plant.step: "" on success, else the message (the state is left as it was).
  std::string step(const double* tau, double h);
  /// plant.Plant.measure: q with the active sensor offsets, qd.
  void measure(double* q, double* qd) const;
  /// plant.Plant.ee_pos: frame "ee" at the true q [m]; false when the model has no such frame.
  bool ee_pos(double* out);
  bool has_ee() const;

  PlantState state;

 private:
  void accel(const Eigen::VectorXd& q, const Eigen::VectorXd& v, const Eigen::VectorXd& tau, Eigen::VectorXd& a);

  struct Impl;
  std::unique_ptr<Impl> impl_;
  int n_ = 0;
  PlantConfig cfg_;
  double band_ = 0.0, inv_band_ = 0.0, max_step_ = 10.0;
  bool friction_ = false;
  Eigen::VectorXd q0_, v0_, tau_max_, neg_tau_max_, fv_, fcp_, fcn_, fcn_neg_;
  // Work arrays (plant.py's _tau, _tq, _qs, _vs, _dq, _dv, _r) and the all-or-nothing copy.
  Eigen::VectorXd u_, tq_, qs_, vs_, dq_, dv_, r_, a_, tmp_;
  PlantState keep_;
};

}  // namespace riapc_fmu
