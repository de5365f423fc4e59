// riapc/model/plant.py and robots.perturbed in C++ (see plant.hpp).  Elementwise loops in the
// order numpy evaluates them (and -ffp-contract=off in CMake: no fused multiply-add), so that
// the native plant equals the Python plant to the bit on the same libpinocchio_default.so.
#include "plant.hpp"

#include <cmath>
#include <cstdio>
#include <sstream>
#include <stdexcept>

#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/multibody.hpp>

#include "riapc/model_io.hpp"
#include "riapc/text_reader.hpp"

namespace riapc_fmu {

namespace {

/// Python's list repr of n copies of x ([1.0, 1.0, ...]).
std::string list_of(double x, int n) {
  std::string s = "[";
  for (int i = 0; i < n; ++i) s += (i ? ", " : "") + riapc::format_number(x);
  return s + "]";
}

}  // namespace

bool parse_disturbance_kind(const std::string& s, DisturbanceKind& out) {
  if (s == "position_jump") out = DisturbanceKind::position_jump;
  else if (s == "sensor_offset") out = DisturbanceKind::sensor_offset;
  else if (s == "torque_pulse") out = DisturbanceKind::torque_pulse;
  else if (s == "velocity_kick") out = DisturbanceKind::velocity_kick;
  else return false;
  return true;
}

std::shared_ptr<Model> model_from_text(const std::string& text) { return std::make_shared<Model>(riapc::read_model_text(text)); }

int model_nv(const Model& m) { return m.nv; }
int model_nq(const Model& m) { return m.nq; }

// ------------------------------------------------------------------ robots.perturbed
std::shared_ptr<Model> perturbed(const Model& model, double mass_scale, double length_scale, double payload_mass,
                                 const double payload_offset[3], const PlantConstants& c) {
  const int n = model.njoints - 1;
  // _per_joint: every scale in SCALE_RANGE (a scalar FMU parameter broadcast to the n joints)
  auto check_scale = [&](double s, const char* name) {
    if (!std::isfinite(s) || s < c.scale_min || s > c.scale_max)
      throw std::runtime_error(std::string(name) + ": every scale must lie in [" + riapc::format_g(c.scale_min) + ", " +
                               riapc::format_g(c.scale_max) + "], got " + list_of(s, n));
  };
  check_scale(mass_scale, "mass_scale");
  check_scale(length_scale, "length_scale");
  if (!(std::isfinite(payload_mass) && 0.0 <= payload_mass && payload_mass <= c.payload_mass_max))
    throw std::runtime_error("payload_mass: must be finite and in [0, " + riapc::format_g(c.payload_mass_max) + "] kg, got " +
                             riapc::format_number(payload_mass));
  for (int k = 0; k < 3; ++k)
    if (!std::isfinite(payload_offset[k]) || std::abs(payload_offset[k]) > c.payload_offset_max)
      throw std::runtime_error("payload_offset: expected 3 finite values within +-" + riapc::format_g(c.payload_offset_max) +
                               " m, got (" + riapc::format_number(payload_offset[0]) + ", " + riapc::format_number(payload_offset[1]) + ", " +
                               riapc::format_number(payload_offset[2]) + ")");
  if (!model.existFrame(c.payload_frame))
    throw std::runtime_error("payload_frame: model has no frame '" + c.payload_frame + "'");

  auto out = std::make_shared<Model>(model);  // model.copy()
  const double ms = mass_scale, isc = mass_scale, ls = length_scale;  // inertia_scale defaults to mass_scale
  for (int j = 1; j < out->njoints; ++j) {
    const auto parent = out->parents[static_cast<std::size_t>(j)];
    if (parent > 0) {  // joint j's placement scales with its parent's link length
      const pinocchio::SE3 M = out->jointPlacements[static_cast<std::size_t>(j)];
      out->jointPlacements[static_cast<std::size_t>(j)] = pinocchio::SE3(M.rotation(), M.translation() * ls);
    }
    const pinocchio::Inertia Y = out->inertias[static_cast<std::size_t>(j)];
    const Eigen::Vector3d com = Y.lever() * ls;
    const Eigen::Matrix3d I_com = Y.inertia().matrix() * isc;  // Python: Y.inertia (3x3) * isc
    out->inertias[static_cast<std::size_t>(j)] = pinocchio::Inertia(Y.mass() * ms, com, I_com);
  }
  for (std::size_t fid = 0; fid < out->frames.size(); ++fid) {  // frames on a scaled link move with it
    pinocchio::Frame& f = out->frames[fid];
    if (f.parentJoint > 0) f.placement = pinocchio::SE3(f.placement.rotation(), f.placement.translation() * ls);
  }
  if (payload_mass > 0.0) {
    const pinocchio::Frame& f = out->frames[out->getFrameId(c.payload_frame)];
    const pinocchio::SE3 oMp =
        f.placement * pinocchio::SE3(Eigen::Matrix3d::Identity(), Eigen::Vector3d(payload_offset[0], payload_offset[1], payload_offset[2]));
    const pinocchio::Inertia payload(payload_mass, Eigen::Vector3d::Zero(), Eigen::Matrix3d::Zero());
    out->appendBodyToJoint(f.parentJoint, payload, oMp);
  }
  return out;
}

// ------------------------------------------------------------------ plant.Plant
struct Plant::Impl {
  std::shared_ptr<const Model> model;
  pinocchio::Data data;
  long ee = -1;
  explicit Impl(std::shared_ptr<const Model> m) : model(std::move(m)), data(*model) {}
};

Plant::Plant(std::shared_ptr<const Model> model, const PlantConfig& config, const PlantConstants& constants,
             const double* q0, const double* v0)
    : impl_(std::make_unique<Impl>(std::move(model))), cfg_(config) {
  const Model& m = *impl_->model;
  if (m.nq != m.nv) throw std::runtime_error("model: only nq == nv is supported");
  n_ = m.nv;
  const int n = n_;
  if (static_cast<int>(cfg_.tau_max.size()) != n)
    throw std::runtime_error("settings.tau_max: expected shape (" + std::to_string(n) + ",)");
  for (double x : cfg_.tau_max)
    if (!(std::isfinite(x) && x > 0.0)) throw std::runtime_error("tau_max: every limit must be > 0 N m");
  if (cfg_.substeps < 1 || cfg_.substeps > constants.max_substeps)
    throw std::runtime_error("substeps: expected an integer in [1, " + std::to_string(constants.max_substeps) + "], got " +
                             std::to_string(cfg_.substeps));
  for (std::size_t i = 0; i < cfg_.disturbances.size(); ++i) {
    const Disturbance& d = cfg_.disturbances[i];
    if (static_cast<int>(d.size.size()) != n)
      throw std::runtime_error("settings.disturbances[" + std::to_string(i) + "].size: expected shape (" + std::to_string(n) + ",)");
    if (!std::isfinite(d.time)) throw std::runtime_error("time: must be finite");
    if (!(std::isfinite(d.duration) && d.duration >= 0.0)) throw std::runtime_error("duration: must be finite and >= 0 s");
    for (double x : d.size)
      if (!std::isfinite(x)) throw std::runtime_error("size: every value must be finite");
  }
  friction_ = cfg_.friction;
  if (friction_) {
    if (!constants.has_friction || static_cast<int>(constants.viscous.size()) != n)
      throw std::runtime_error("friction: resources/plant.txt has no friction table for this " + std::to_string(n) +
                               "-joint arm (PUMA560_FRICTION needs 6 joints)");
    fv_ = Eigen::Map<const Eigen::VectorXd>(constants.viscous.data(), n);
    fcp_ = Eigen::Map<const Eigen::VectorXd>(constants.coulomb_pos.data(), n);
    fcn_ = Eigen::Map<const Eigen::VectorXd>(constants.coulomb_neg.data(), n);
    fcn_neg_ = -fcn_;
    band_ = constants.coulomb_band;
    inv_band_ = band_ > 0.0 ? 1.0 / band_ : 0.0;
  }
  max_step_ = constants.max_step;
  q0_ = Eigen::Map<const Eigen::VectorXd>(q0, n);
  v0_ = Eigen::Map<const Eigen::VectorXd>(v0, n);
  for (int i = 0; i < n; ++i)
    if (!std::isfinite(q0_[i]) || !std::isfinite(v0_[i])) throw std::runtime_error("q0/v0: every value must be finite");
  tau_max_ = Eigen::Map<const Eigen::VectorXd>(cfg_.tau_max.data(), n);
  neg_tau_max_ = -tau_max_;
  if (m.existFrame("ee")) impl_->ee = static_cast<long>(m.getFrameId("ee"));
  for (Eigen::VectorXd* w : {&u_, &tq_, &qs_, &vs_, &dq_, &dv_, &r_, &a_, &tmp_}) w->setZero(n);
  reset();
  keep_ = state;
}

Plant::~Plant() = default;

void Plant::reset() {
  state.t = 0.0;
  state.q = q0_;
  state.v = v0_;
  state.fired.assign(cfg_.disturbances.size(), 0);
  state.tau_applied.setZero(n_);
  state.saturated = false;
}

bool Plant::has_ee() const { return impl_->ee >= 0; }

bool Plant::ee_pos(double* out) {
  if (impl_->ee < 0) return false;
  const Model& m = *impl_->model;
  // framesForwardKinematics restricted to the one frame read (the same products, in libpinocchio_default.so):
  // the joint placements, then oMf[ee] = oMi[parent] * placement (not the arm's other frames).
  pinocchio::forwardKinematics(m, impl_->data, Eigen::Ref<const Eigen::VectorXd>(state.q));
  const Eigen::Vector3d p = pinocchio::updateFramePlacement(m, impl_->data, static_cast<pinocchio::FrameIndex>(impl_->ee)).translation();
  for (int k = 0; k < 3; ++k) out[k] = p[k];
  return true;
}

void Plant::measure(double* q, double* qd) const {
  const PlantState& s = state;
  for (int i = 0; i < n_; ++i) q[i] = s.q[i];
  for (const Disturbance& d : cfg_.disturbances)
    if (d.kind == DisturbanceKind::sensor_offset && d.time - 1e-12 <= s.t && s.t < d.time + d.duration - 1e-12)
      for (int i = 0; i < n_; ++i) q[i] += d.size[static_cast<std::size_t>(i)];  // q += d.size
  for (int i = 0; i < n_; ++i) qd[i] = s.v[i];
}

// plant.Plant._accel
void Plant::accel(const Eigen::VectorXd& q, const Eigen::VectorXd& v, const Eigen::VectorXd& tau, Eigen::VectorXd& a) {
  const Model& m = *impl_->model;
  const Eigen::VectorXd* torque = &tau;
  if (friction_) {
    const int n = n_;
    if (band_ > 0.0) {
      // Coulomb: Tc+ min(v/band, 1) for v > 0, Tc- min(-v/band, 1) for v < 0.
      const double inv = inv_band_;  // np.multiply(v, 1.0 / self._band, out=r): 1.0 / band_, computed once
      for (int i = 0; i < n; ++i) {
        double r = v[i] * inv;
        r = r < -1.0 ? -1.0 : (r > 1.0 ? 1.0 : r);  // np.clip(r, -1.0, 1.0)
        r_[i] = r;
        tq_[i] = (r > 0.0 ? fcp_[i] : fcn_neg_[i]) * r;
      }
    } else {
      for (int i = 0; i < n; ++i) tq_[i] = v[i] > 0.0 ? fcp_[i] : (v[i] < 0.0 ? fcn_[i] : 0.0);
    }
    for (int i = 0; i < n; ++i) tq_[i] = tq_[i] + fv_[i] * v[i];  // tq += self._fv * v
    for (int i = 0; i < n; ++i) tq_[i] = tau[i] - tq_[i];         // np.subtract(tau, tq, out=tq)
    torque = &tq_;
  }
  a = pinocchio::aba(m, impl_->data, Eigen::Ref<const Eigen::VectorXd>(q), Eigen::Ref<const Eigen::VectorXd>(v),
                     Eigen::Ref<const Eigen::VectorXd>(*torque), pinocchio::Convention::LOCAL);
}

// plant.Plant.step
std::string Plant::step(const double* tau, double h) {
  const int n = n_;
  Eigen::VectorXd& u = u_;
  for (int i = 0; i < n; ++i) u[i] = tau[i];
  for (int i = 0; i < n; ++i)
    if (!std::isfinite(u[i])) return "tau: every value must be finite";
  if (!(std::isfinite(h) && 0.0 < h && h <= max_step_))
    return "h: step must be finite, > 0 and <= " + riapc::format_g(max_step_) + " s, got " + riapc::format_number(h);
  PlantState& s = state;
  const double t0 = s.t;
  keep_.q = s.q;  // all-or-nothing
  keep_.v = s.v;
  keep_.fired = s.fired;
  keep_.tau_applied = s.tau_applied;
  keep_.saturated = s.saturated;
  const double tol = 1e-9 * h;
  // Saturation first.
  bool saturated = false;
  for (int i = 0; i < n; ++i) saturated = saturated || u[i] > tau_max_[i] || u[i] < neg_tau_max_[i];
  for (int i = 0; i < n; ++i) u[i] = std::min(std::max(u[i], neg_tau_max_[i]), tau_max_[i]);  // np.clip
  // Disturbances active in this step.
  for (std::size_t k = 0; k < cfg_.disturbances.size(); ++k) {
    const Disturbance& d = cfg_.disturbances[k];
    const bool one_shot = d.kind == DisturbanceKind::position_jump || d.kind == DisturbanceKind::velocity_kick;
    if (one_shot) {
      if (!s.fired[k] && d.time < t0 + h - tol) {
        Eigen::VectorXd& x = d.kind == DisturbanceKind::position_jump ? s.q : s.v;
        for (int i = 0; i < n; ++i) x[i] += d.size[static_cast<std::size_t>(i)];
        s.fired[k] = 1;
      }
    } else if (d.kind == DisturbanceKind::torque_pulse && d.time - tol <= t0 && t0 < d.time + d.duration - tol) {
      for (int i = 0; i < n; ++i) u[i] += d.size[static_cast<std::size_t>(i)];
    }
  }
  s.tau_applied = u;
  s.saturated = saturated;

  const int m = cfg_.substeps;
  const double hs = h / m;
  const double c2 = 0.5 * hs, c6 = hs / 6.0;
  Eigen::VectorXd &q = s.q, &v = s.v, &qs = qs_, &vs = vs_, &dq = dq_, &dv = dv_, &a = a_;
  for (int it = 0; it < m; ++it) {
    // k1
    accel(q, v, u, a);
    for (int i = 0; i < n; ++i) {
      dq[i] = v[i];
      dv[i] = a[i];
    }
    // k2
    for (int i = 0; i < n; ++i) {
      qs[i] = v[i] * c2 + q[i];
      vs[i] = a[i] * c2 + v[i];
    }
    accel(qs, vs, u, a);
    for (int i = 0; i < n; ++i) {
      dq[i] = dq[i] + 2.0 * vs[i];
      dv[i] = dv[i] + 2.0 * a[i];
    }
    // k3
    for (int i = 0; i < n; ++i) {
      qs[i] = vs[i] * c2 + q[i];
      vs[i] = a[i] * c2 + v[i];
    }
    accel(qs, vs, u, a);
    for (int i = 0; i < n; ++i) {
      dq[i] = dq[i] + 2.0 * vs[i];
      dv[i] = dv[i] + 2.0 * a[i];
    }
    // k4
    for (int i = 0; i < n; ++i) {
      qs[i] = vs[i] * hs + q[i];
      vs[i] = a[i] * hs + v[i];
    }
    accel(qs, vs, u, a);
    for (int i = 0; i < n; ++i) {
      dq[i] = dq[i] + vs[i];
      dv[i] = dv[i] + a[i];
    }
    for (int i = 0; i < n; ++i) {
      q[i] = q[i] + c6 * dq[i];
      v[i] = v[i] + c6 * dv[i];
    }
  }
  if (!(q.allFinite() && v.allFinite())) {
    s.q = keep_.q;
    s.v = keep_.v;
    s.fired = keep_.fired;
    s.tau_applied = keep_.tau_applied;
    s.saturated = keep_.saturated;
    return "step [" + riapc::format_g(t0) + ", " + riapc::format_g(t0 + h) + "] s: the integration gave a non-finite state (h = " + riapc::format_g(h) +
           " s over " + std::to_string(m) + " RK4 sub-steps is too long for this torque and state); the state was kept";
  }
  s.t = t0 + h;
  return "";
}

}  // namespace riapc_fmu
