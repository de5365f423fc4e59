// RIAPCController (native): LQ / LQ+robust / IAPC / RIAPC on the compiled core (riapc::Controller,
// native/include/riapc/controller.hpp) as an FMI 2.0 Co-Simulation slave.  Mirrors
// fmu_src/riapc_controller.py: the settings are ControllerSettings() (resources/settings.txt)
// with the FMU parameters fed in by name (`feeds` = "settings.<field>"), the built-in reference
// comes from resources/reference.txt, tau is computed during fmi2DoStep(t_k, h) from the inputs
// set at t_k (no direct feedthrough).
#include <cmath>
#include <map>
#include <memory>
#include <mutex>
#include <sstream>
#include <string>

#include "riapc/controller.hpp"
#include "riapc/linearizer.hpp"
#include "riapc/model_io.hpp"
#include "riapc/riccati.hpp"
#include "riapc/settings.hpp"
#include "resources.hpp"
#include "slave.hpp"

namespace riapc_fmu {
namespace {

struct ControllerResources {
  std::shared_ptr<const VariableMap> vars;
  std::string model_text;
  std::string settings_text;  // ControllerSettings() as riapc.control.native.settings_text writes it
  std::shared_ptr<const riapc::Reference> reference;
  std::vector<double> qdd;  // the reference's accelerations (shipped for other tools; the core needs tau_N)
};

/// settings.txt as ordered (key, rest of line) pairs.
std::vector<std::pair<std::string, std::string>> settings_lines(const std::string& text) {
  std::vector<std::pair<std::string, std::string>> out;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    std::istringstream ss(line);
    std::string key;
    if (!(ss >> key) || key == "end") continue;
    std::string rest;
    std::getline(ss, rest);
    out.emplace_back(key, rest);
  }
  return out;
}

std::shared_ptr<const ControllerResources> load(const std::string& dir) {
  // Never destroyed (no static destructor to run at exit or dlclose while a host still frees instances).
  static std::mutex* mutex = new std::mutex;
  static auto* cache = new std::map<std::string, std::weak_ptr<const ControllerResources>>;
  std::lock_guard<std::mutex> lock(*mutex);
  if (auto hit = (*cache)[dir].lock()) return hit;
  auto r = std::make_shared<ControllerResources>();
  auto vars = std::make_shared<VariableMap>(read_variables(dir + "/variables.txt"));
  if (vars->kind != "controller")
    throw ResourceError("resources/variables.txt: kind '" + vars->kind + "', this binary is a controller FMU");
  r->vars = vars;
  r->model_text = read_file(dir + "/model.txt");
  r->settings_text = read_file(dir + "/settings.txt");
  ReferenceFile ref = read_reference(dir + "/reference.txt");
  r->reference = ref.ref;
  r->qdd = std::move(ref.qdd);
  // Validate now, so that a malformed file is an fmi2Instantiate error, not a later surprise.
  riapc::Settings s;
  try {
    s = riapc::read_settings_text(r->settings_text);
  } catch (const riapc::SettingsFormatError& e) {
    throw ResourceError(std::string("resources/settings.txt: ") + e.what());
  }
  std::shared_ptr<riapc::Linearizer> lin;
  try {
    lin = riapc::Linearizer::from_text(r->model_text, s.sample_time, s.discretization);
  } catch (const riapc::ModelFormatError& e) {
    throw ResourceError(std::string("resources/model.txt: ") + e.what());
  }
  if (lin->nv() != vars->joints || s.n() != vars->joints || r->reference->n != vars->joints)
    throw ResourceError("resources/: model.txt has " + std::to_string(lin->nv()) + " joints, settings.txt " +
                        std::to_string(s.n()) + ", reference.txt " + std::to_string(r->reference->n) + ", variables.txt " +
                        std::to_string(vars->joints));
  (*cache)[dir] = r;
  return r;
}

/// A parameter value as settings-text words (Reals to the bit, an enumeration as its item name).
std::string words_of(const std::vector<const ScalarVar*>& vs, const Values& v, std::string& error) {
  std::string out;
  for (const ScalarVar* x : vs) {
    const auto slot = static_cast<std::size_t>(x->slot);
    std::string w;
    switch (x->type) {
      case Type::Real: w = repr(v.r[slot]); break;
      case Type::Integer:
        w = std::to_string(v.i[slot]);
        if (!x->items.empty()) {
          w.clear();
          for (const auto& it : x->items)
            if (it.second == v.i[slot]) w = it.first;
          if (w.empty()) {
            error = "parameter " + x->name + " = " + std::to_string(v.i[slot]) + " is not one of its items";
            return "";
          }
        }
        break;
      case Type::Boolean: w = v.b[slot] ? "true" : "false"; break;
      case Type::String:
        w = v.s[slot];
        if (w.empty() || w.find_first_of(" \t\r\n\v\f") != std::string::npos) {
          error = "parameter " + x->name + " = '" + clip(w) + "' must be one word";
          return "";
        }
        break;
    }
    out += (out.empty() ? "" : " ") + w;
  }
  return out;
}

class ControllerSlave final : public Slave {
 public:
  ControllerSlave(const std::string& name, const fmi2CallbackFunctions* cb, bool logging,
                  std::shared_ptr<const ControllerResources> res)
      : Slave(name, cb, logging, res->vars), res_(std::move(res)) {
    const VariableMap& m = vars();
    q_ = m.feed("step.q");
    qd_ = m.feed("step.qd");
    q_ref_ = m.feed("step.ref.q");
    qd_ref_ = m.feed("step.ref.qd");
    qdd_ref_ = m.feed("step.ref.qdd");
    tau_ = m.feed("step.tau");
    alpha_ = m.feed("info.alpha").at(0);
    rho_ = m.feed("info.rho").at(0);
    feasible_ = m.feed("info.feasible").at(0);
    name_ = m.feed("controller.name").at(0);
    source_ = m.feed("controller.reference").at(0);
    const int n = m.joints;
    for (auto* f : {&q_, &qd_, &q_ref_, &qd_ref_, &qdd_ref_, &tau_})
      if (static_cast<int>(f->size()) != n)
        throw ResourceError("variables.txt: " + f->at(0)->base + " has " + std::to_string(f->size()) + " elements, the arm " +
                            std::to_string(n) + " joints");
    // Every "settings.<field>" parameter must be a field of settings.txt (checked now, by name).
    std::map<std::string, bool> fields;
    for (const auto& kv : settings_lines(res_->settings_text)) fields[kv.first] = true;
    for (const ScalarVar& v : m.vars) {
      if (v.causality != Causality::parameter || v.feeds.rfind("settings.", 0) != 0) continue;
      const std::string field = v.feeds.substr(9);
      if (!fields.count(field))
        throw ResourceError("variables.txt: parameter " + v.name + " feeds '" + v.feeds + "', which settings.txt does not have");
      auto& list = settings_[field];
      if (list.empty() || list.back() != &v) list.push_back(&v);
    }
    buf_.assign(static_cast<std::size_t>(5 * n), 0.0);
  }

 protected:
  std::string on_exit_init() override {
    const std::string key = parameter_key();
    if (core_ && key == key_) {
      core_->reset();
    } else {
      core_.reset();
      std::string msg;
      auto c = build(msg);
      if (!c) return msg;
      core_ = std::move(c);
      key_ = key;
    }
    // Outputs before the first step: the nominal torque at the start time (0 for an external reference).
    const riapc::Reference* ref = core_->has_reference() ? &core_->reference() : nullptr;
    const long k = ref ? ref->index(start_time()) : 0;
    for (std::size_t i = 0; i < tau_.size(); ++i)
      real(tau_[i]) = ref ? ref->tau[static_cast<std::size_t>(k) * tau_.size() + i] : 0.0;
    real(alpha_) = 0.0;
    real(rho_) = core_->get_state().rho;
    set_boolean_value(feasible_, true);
    return "";
  }

  std::string on_step(double t, double h) override {
    const double hs = core_->settings().sample_time;
    if (!(std::isfinite(h) && std::abs(h - hs) <= 1e-9 * hs))
      return "communicationStepSize = " + num(h) + " must equal sample_time = " + num(hs) + " s; step discarded";
    const bool external = !core_->has_reference();
    std::string msg = external ? check_inputs({&q_, &qd_, &q_ref_, &qd_ref_, &qdd_ref_}, t) : check_inputs({&q_, &qd_}, t);
    if (!msg.empty()) return msg;
    const std::size_t n = q_.size();
    double* b = buf_.data();
    const std::vector<const ScalarVar*>* src[5] = {&q_, &qd_, &q_ref_, &qd_ref_, &qdd_ref_};
    for (int a = 0; a < (external ? 5 : 2); ++a)
      for (std::size_t i = 0; i < n; ++i) b[a * n + i] = real((*src[a])[i]);
    core_->get_state(saved_);  // a refused step leaves the controller as it was (saved_ keeps its capacity)
    try {
      if (external) core_->step_external(b, b + n, b + 2 * n, b + 3 * n, b + 4 * n, out_);
      else core_->step(t, b, b + n, out_);
    } catch (const std::exception& e) {  // riapc::InputError, riapc::RiccatiError, Eigen/Pinocchio size errors
      core_->set_state(saved_);
      const std::string what = *e.what() ? e.what() : "the core failed";
      return "at t = " + num(t) + ": " + clip(what) + largest_input(b, n) + "; step discarded";
    }
    // The outputs against their table bounds (tau, rho: TAU_GARBAGE) are checked by Slave::do_step
    // (check_outputs, then on_undo_step); alpha must lie in [0, 1] (riapc_controller_slave.py).
    if (!(std::isfinite(out_.alpha) && 0.0 <= out_.alpha && out_.alpha <= 1.0)) {
      core_->set_state(saved_);
      return "output alpha = " + num(out_.alpha) + " at t = " + num(t) + " is not in [0, 1]" + largest_input(b, n) +
             "; step discarded";
    }
    for (std::size_t i = 0; i < n; ++i) real(tau_[i]) = out_.tau[i];
    real(alpha_) = out_.alpha;
    real(rho_) = out_.rho;
    set_boolean_value(feasible_, out_.feasible);
    return "";
  }

  void on_undo_step() override { core_->set_state(saved_); }

  void on_reset() override {
    if (core_) core_->reset();
  }

  void save_model(Writer& w) const override {
    const riapc::State s = core_->get_state();
    w.u64(static_cast<std::uint64_t>(core_->gains()));
    w.i64(s.steps);
    w.f64(s.rho);
    w.f64(s.alpha);
    w.u64(s.have_previous ? 1 : 0);
    w.f64s(s.tau_fb_prev);
    w.f64s(s.dxi_drho_prev);
    w.f64s(s.dtau_drho_prev);
    w.f64s(s.P);
    w.f64s(s.K);
    w.f64s(s.A);
    w.f64s(s.B);
    w.i64(s.exact_solves);
    w.i64(s.doublings);
  }

  void load_model(Reader& r) override {
    const std::size_t n = static_cast<std::size_t>(vars().joints), nx = 2 * n;
    const std::uint64_t g = r.u64();
    if (g != 1 && g != 2) throw BlobError("bad number of gains");
    riapc::State s;
    s.steps = r.i64();
    s.rho = r.f64();
    s.alpha = r.f64();
    s.have_previous = r.u64() != 0;
    s.tau_fb_prev = r.f64s(n);
    s.dxi_drho_prev = r.f64s(nx);
    s.dtau_drho_prev = r.f64s(n);
    s.P = r.f64s(g * nx * nx);
    s.K = r.f64s(g * n * nx);
    s.A = r.f64s(nx * nx);
    s.B = r.f64s(nx * n);
    s.exact_solves = r.i64();
    s.doublings = r.i64();
    // Rebuild the controller when the restored parameters differ (riapc_controller.py _restore_extra).
    const std::string key = parameter_key();
    std::unique_ptr<riapc::Controller> fresh;
    if (!core_ || key != key_) {
      std::string msg = check_parameters();
      if (msg.empty()) fresh = build(msg);
      if (!fresh) throw std::runtime_error(msg);
    }
    riapc::Controller& c = fresh ? *fresh : *core_;
    c.set_state(s);  // throws riapc::InputError on a state of another kind or size
    if (fresh) {
      core_ = std::move(fresh);
      key_ = key;
    }
  }

 private:
  /// " (largest input: qd[3] = 1e+10)": which measured input was the most extreme in a failed step.
  std::string largest_input(const double* b, std::size_t n) const {
    const ScalarVar* worst = q_[0];
    double big = -1.0;
    for (int a = 0; a < 2; ++a)
      for (std::size_t i = 0; i < n; ++i)
        if (std::abs(b[a * n + i]) > big) {
          big = std::abs(b[a * n + i]);
          worst = a == 0 ? q_[i] : qd_[i];
        }
    return " (largest input: " + worst->name + " = " + num(real(worst)) + ")";
  }

  /// The controller for the current parameters, or nullptr with `msg` naming the parameter.
  std::unique_ptr<riapc::Controller> build(std::string& msg) {
    // ControllerSettings().replace(**feeds): settings.txt with the fed fields replaced.
    std::string text;
    for (const auto& kv : settings_lines(res_->settings_text)) {
      auto it = settings_.find(kv.first);
      if (it == settings_.end()) {
        text += kv.first + kv.second + "\n";
      } else {
        const std::string w = words_of(it->second, values(), msg);
        if (!msg.empty()) return nullptr;
        text += kv.first + " " + w + "\n";
      }
    }
    text += "end\n";
    try {
      const riapc::Settings s = riapc::read_settings_text(text);
      const riapc::Kind kind = riapc::parse_kind(item(name_));
      std::shared_ptr<const riapc::Reference> ref;
      if (integer(source_) == 0) {
        ref = res_->reference;
        if (std::abs(s.sample_time - ref->h) > 1e-12 * ref->h) {
          msg = "invalid parameter sample_time = " + num(s.sample_time) + " s: the built-in reference " +
                "(resources/reference.txt) is sampled at " + num(ref->h) + " s; use reference_source = 1 or an FMU " +
                "built with that sample time";
          return nullptr;
        }
      }
      auto lin = riapc::Linearizer::from_text(res_->model_text, s.sample_time, s.discretization);
      return riapc::make_controller(kind, lin, s, ref);
    } catch (const std::exception& e) {  // SettingsFormatError, ModelFormatError, RiccatiError
      msg = std::string("invalid parameter ") + e.what();
    }
    return nullptr;
  }

  std::shared_ptr<const ControllerResources> res_;
  std::vector<const ScalarVar*> q_, qd_, q_ref_, qd_ref_, qdd_ref_, tau_;
  const ScalarVar *alpha_, *rho_, *feasible_, *name_, *source_;
  std::map<std::string, std::vector<const ScalarVar*>> settings_;  // settings field -> its parameter scalars
  std::unique_ptr<riapc::Controller> core_;
  std::string key_;
  riapc::StepResult out_;
  riapc::State saved_;
  std::vector<double> buf_;
};

}  // namespace

std::unique_ptr<Slave> create_slave(const std::string& instance, const std::string& resources, const char* guid,
                                    const fmi2CallbackFunctions* cb, bool logging, std::string& error, int api) {
  return create_checked<ControllerSlave>(instance, resources, guid, cb, logging, error, load, api);
}

}  // namespace riapc_fmu
