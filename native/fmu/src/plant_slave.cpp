// PUMA560Plant (native): the true arm of riapc/model/plant.py as an FMI 2.0 Co-Simulation slave.
// Mirrors fmu_src/puma560_plant.py (the pythonfmu adapter): parameters by `feeds` from
// resources/variables.txt, the perturbed model built at fmi2ExitInitializationMode, one
// all-or-nothing step per fmi2DoStep, outputs published after it.
#include <cmath>
#include <map>
#include <memory>
#include <mutex>
#include <string>

#include "plant.hpp"
#include "riapc/model_io.hpp"
#include "slave.hpp"

namespace riapc_fmu {
namespace {

struct PlantResources {
  std::shared_ptr<const VariableMap> vars;
  std::shared_ptr<const Model> model;  // the nominal arm (model.txt)
  PlantConstants constants;
};

/// Read model.txt into a Model; throws ResourceError naming the file.
std::shared_ptr<Model> read_model_file(const std::string& path) {
  const std::string text = read_file(path);
  try {
    return model_from_text(text);
  } catch (const riapc::ModelFormatError& e) {
    throw ResourceError("resources/model.txt: " + std::string(e.what()));
  }
}

std::shared_ptr<const PlantResources> load(const std::string& dir) {
  // Never destroyed (no static destructor to run at exit or dlclose while a host still frees instances).
  static std::mutex* mutex = new std::mutex;
  static auto* cache = new std::map<std::string, std::weak_ptr<const PlantResources>>;
  std::lock_guard<std::mutex> lock(*mutex);
  if (auto hit = (*cache)[dir].lock()) return hit;
  auto r = std::make_shared<PlantResources>();
  auto vars = std::make_shared<VariableMap>(read_variables(dir + "/variables.txt"));
  if (vars->kind != "plant")
    throw ResourceError("resources/variables.txt: kind '" + vars->kind + "', this binary is a plant FMU");
  r->vars = vars;
  r->model = read_model_file(dir + "/model.txt");
  if (model_nv(*r->model) != vars->joints || model_nq(*r->model) != vars->joints)
    throw ResourceError("resources/model.txt: the arm has " + std::to_string(model_nv(*r->model)) +
                        " joints, variables.txt " + std::to_string(vars->joints));
  r->constants = read_plant_constants(dir + "/plant.txt", vars->joints);
  (*cache)[dir] = r;
  return r;
}

class PlantSlave final : public Slave {
 public:
  PlantSlave(const std::string& name, const fmi2CallbackFunctions* cb, bool logging, std::shared_ptr<const PlantResources> res)
      : Slave(name, cb, logging, res->vars), res_(std::move(res)) {
    const VariableMap& m = vars();
    tau_ = m.feed("step.tau");
    q_ = m.feed("measure.q");
    qd_ = m.feed("measure.qd");
    q_true_ = m.feed("state.q");
    qd_true_ = m.feed("state.v");
    tau_applied_ = m.feed("state.tau_applied");
    saturated_ = m.feed("state.saturated").at(0);
    ee_ = m.feed_opt("ee_pos");
    q0_ = m.feed("plant.q0");
    v0_ = m.feed("plant.v0");
    tau_max_ = m.feed("settings.tau_max");
    friction_ = m.feed("settings.friction").at(0);
    substeps_ = m.feed("settings.substeps").at(0);
    payload_mass_ = m.feed("perturbed.payload_mass").at(0);
    payload_offset_ = m.feed("perturbed.payload_offset");
    mass_scale_ = m.feed("perturbed.mass_scale").at(0);
    length_scale_ = m.feed("perturbed.length_scale").at(0);
    kind_ = m.feed("disturbance.kind").at(0);
    duration_ = m.feed("disturbance.duration").at(0);
    for (int i = 1;; ++i) {
      const std::string key = "disturbance[" + std::to_string(i) + "]";
      auto t = m.feed_opt(key + ".time");
      if (t.empty()) break;
      events_.push_back({t.at(0), m.feed(key + ".size")});
    }
    const int n = m.joints;
    for (auto* f : {&tau_, &q_, &qd_, &q_true_, &qd_true_, &tau_applied_, &q0_, &v0_, &tau_max_})
      if (static_cast<int>(f->size()) != n)
        throw ResourceError("variables.txt: " + f->at(0)->base + " has " + std::to_string(f->size()) + " elements, the arm " +
                            std::to_string(n) + " joints");
    if (payload_offset_.size() != 3 || (!ee_.empty() && ee_.size() != 3))
      throw ResourceError("variables.txt: payload_offset and ee_pos need 3 elements");
    for (const Event& e : events_)
      if (static_cast<int>(e.size.size()) != n) throw ResourceError("variables.txt: a disturbance size has the wrong length");
    // ee_pos (forward kinematics, ~3 % of a step) is computed when a host reads it, not at every step.
    // A step need not check it: q is finite after every accepted step (Plant::step), and the frame's
    // position is a sum of finite link translations rotated by matrices with entries in [-1, 1]:
    // always finite, and it has no bound in variables.txt.
    for (const ScalarVar* v : ee_)
      if (v->has_high) throw ResourceError("variables.txt: ee_pos has a bound; it is computed lazily and never checked");
    if (!ee_.empty()) set_lazy_outputs(ee_);
  }

 protected:
  void on_enter_init() override {  // puma560_plant.py _on_enter_init: q, qd show the start state
    for (std::size_t i = 0; i < q_.size(); ++i) {
      real(q_[i]) = real(q0_[i]);
      real(qd_[i]) = real(v0_[i]);
    }
  }

  std::string on_exit_init() override {
    const std::string key = parameter_key();
    if (plant_ && key == key_) {
      plant_->reset();
    } else {
      plant_.reset();
      try {
        plant_ = build();
      } catch (const std::exception& e) {
        return std::string("invalid parameters: ") + e.what();
      }
      key_ = key;
    }
    if (!ee_.empty() && !plant_->has_ee()) return "invalid parameters: ee_pos: the model has no 'ee' frame";
    saved_ = plant_->state;  // sized here: on_step's copy then allocates nothing, the first step's included
    publish();
    return "";
  }

  std::string on_step(double t, double h) override {
    std::string msg = check_inputs({&tau_}, t);
    if (!msg.empty()) {
      const auto at = msg.find("is not finite");
      if (at != std::string::npos) msg.replace(at, 13, "is not a finite torque");
      return msg;
    }
    if (!std::isfinite(h)) return "communicationStepSize = " + num(h) + " is not finite; step discarded";
    if (!(h > 0.0)) return "communicationStepSize = " + num(h) + " must be > 0; step discarded";
    saved_ = plant_->state;  // a refused step changes nothing (also one whose outputs fail check_outputs)
    plant_->state.t = t;     // the plant's time is the FMU time (self._plant.t = t)
    for (std::size_t i = 0; i < tau_.size(); ++i) u_[i] = real(tau_[i]);
    msg = plant_->step(u_.data(), h);
    if (!msg.empty()) {
      plant_->state = saved_;
      return "at t = " + num(t) + ": " + msg + "; step discarded";
    }
    publish();
    return "";
  }

  void on_undo_step() override { plant_->state = saved_; }

  void on_reset() override {
    if (plant_) plant_->reset();
  }

  void save_model(Writer& w) const override {
    const PlantState& s = plant_->state;
    w.f64(s.t);
    w.f64s(std::vector<double>(s.q.data(), s.q.data() + s.q.size()));
    w.f64s(std::vector<double>(s.v.data(), s.v.data() + s.v.size()));
    w.f64s(std::vector<double>(s.tau_applied.data(), s.tau_applied.data() + s.tau_applied.size()));
    w.u64(s.fired.size());
    for (char f : s.fired) w.u64(f ? 1 : 0);
    w.u64(s.saturated ? 1 : 0);
  }

  void load_model(Reader& r) override {
    const int n = vars().joints;
    PlantState s;
    s.t = r.f64();
    auto vec = [&](Eigen::VectorXd& x) {
      const std::vector<double> v = r.f64s(static_cast<std::size_t>(n));
      x = Eigen::Map<const Eigen::VectorXd>(v.data(), n);
    };
    vec(s.q);
    vec(s.v);
    vec(s.tau_applied);
    const std::uint64_t nf = r.u64();
    if (nf > 1000) throw BlobError("bad disturbance count");
    for (std::uint64_t k = 0; k < nf; ++k) s.fired.push_back(r.u64() != 0 ? 1 : 0);
    s.saturated = r.u64() != 0;
    // Rebuild the plant when the restored parameters differ (puma560_plant.py _restore_extra).
    const std::string key = parameter_key();
    std::unique_ptr<Plant> fresh;
    if (!plant_ || key != key_) {
      const std::string msg = check_parameters();
      if (!msg.empty()) throw std::runtime_error(msg);
      fresh = build();
    }
    Plant& p = fresh ? *fresh : *plant_;
    if (s.fired.size() != p.state.fired.size()) throw BlobError("the state has another number of disturbances");
    if (fresh) {
      plant_ = std::move(fresh);
      key_ = key;
    }
    plant_->state = s;
  }

 private:
  struct Event {
    const ScalarVar* time;
    std::vector<const ScalarVar*> size;
  };

  std::unique_ptr<Plant> build() {
    const int n = vars().joints;
    double offset[3];
    for (int k = 0; k < 3; ++k) offset[k] = real(payload_offset_[static_cast<std::size_t>(k)]);
    std::shared_ptr<const Model> model =
        perturbed(*res_->model, real(mass_scale_), real(length_scale_), real(payload_mass_), offset, res_->constants);
    PlantConfig cfg;
    for (const ScalarVar* v : tau_max_) cfg.tau_max.push_back(real(v));
    cfg.friction = boolean(friction_);
    cfg.substeps = integer(substeps_);
    DisturbanceKind kind;
    if (!parse_disturbance_kind(item(kind_), kind))
      throw std::runtime_error("kind: unknown disturbance kind " + std::to_string(integer(kind_)));
    for (const Event& e : events_) {
      Disturbance d;
      d.time = real(e.time);
      d.kind = kind;
      d.duration = real(duration_);
      bool any = false;
      for (const ScalarVar* v : e.size) {
        d.size.push_back(real(v));
        any = any || real(v) != 0.0;
      }
      if (any) cfg.disturbances.push_back(d);  // an all-zero event is off
    }
    std::vector<double> q0(static_cast<std::size_t>(n)), v0(static_cast<std::size_t>(n));
    for (int i = 0; i < n; ++i) {
      q0[static_cast<std::size_t>(i)] = real(q0_[static_cast<std::size_t>(i)]);
      v0[static_cast<std::size_t>(i)] = real(v0_[static_cast<std::size_t>(i)]);
    }
    u_.assign(static_cast<std::size_t>(n), 0.0);
    return std::make_unique<Plant>(model, cfg, res_->constants, q0.data(), v0.data());
  }

  // puma560_plant.py _publish
  void publish() {
    Plant& p = *plant_;
    const std::size_t n = q_.size();
    std::vector<double>& q = mq_;
    std::vector<double>& qd = mqd_;
    q.resize(n);
    qd.resize(n);
    p.measure(q.data(), qd.data());
    for (std::size_t i = 0; i < n; ++i) {
      real(q_[i]) = q[i];
      real(qd_[i]) = qd[i];
      real(q_true_[i]) = p.state.q[static_cast<Eigen::Index>(i)];
      real(qd_true_[i]) = p.state.v[static_cast<Eigen::Index>(i)];
      real(tau_applied_[i]) = p.state.tau_applied[static_cast<Eigen::Index>(i)];
    }
    set_boolean_value(saturated_, p.state.saturated);
    mark_stale();  // ee_pos: refresh_lazy, when read
  }

  void refresh_lazy() override {
    double e[3];
    if (plant_ && !ee_.empty() && plant_->ee_pos(e))
      for (int k = 0; k < 3; ++k) real(ee_[static_cast<std::size_t>(k)]) = e[k];
  }

  std::shared_ptr<const PlantResources> res_;
  std::vector<const ScalarVar*> tau_, q_, qd_, q_true_, qd_true_, tau_applied_, ee_, q0_, v0_, tau_max_, payload_offset_;
  const ScalarVar *saturated_, *friction_, *substeps_, *payload_mass_, *mass_scale_, *length_scale_, *kind_, *duration_;
  std::vector<Event> events_;
  std::unique_ptr<Plant> plant_;
  PlantState saved_;
  std::string key_;
  std::vector<double> u_, mq_, mqd_;
};

}  // namespace

std::unique_ptr<Slave> create_slave(const std::string& instance, const std::string& resources, const char* guid,
                                    const fmi2CallbackFunctions* cb, bool logging, std::string& error, int api) {
  return create_checked<PlantSlave>(instance, resources, guid, cb, logging, error, load, api);
}

}  // namespace riapc_fmu
