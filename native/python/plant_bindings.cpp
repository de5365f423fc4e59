// riapc._native.Plant: the native plant FMU's C++ plant (native/fmu/src/plant.cpp, compiled into this
// module from the same source) for Python.  riapc.model.native_plant.NativePlant wraps it with the
// interface of riapc.model.plant.Plant; the pythonfmu plant slave steps it.  Thin: every check and
// every number is in plant.cpp; this file converts arrays and errors.  Added to the module by
// bindings.cpp (riapc_bind_plant).
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "plant.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

using In = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Out = nb::ndarray<double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Arr = nb::ndarray<nb::numpy, double, nb::ndim<1>>;

// A new (n,) numpy array owning a copy of p[0..n).
Arr copy_out(const double* p, size_t n) {
  double* buf = new double[n > 0 ? n : 1];
  for (size_t i = 0; i < n; ++i) buf[i] = p[i];
  nb::capsule owner(buf, [](void* b) noexcept { delete[] static_cast<double*>(b); });
  return Arr(buf, {n}, owner);
}

void need(size_t got, int n, const char* name) {
  if (static_cast<int>(got) != n) throw nb::value_error((std::string(name) + ": expected " + std::to_string(n) + " values").c_str());
}

Eigen::VectorXd vec(const std::vector<double>& x) { return Eigen::Map<const Eigen::VectorXd>(x.data(), static_cast<Eigen::Index>(x.size())); }

class PyPlant {
 public:
  // The arguments are riapc.model.plant.Plant's, already validated there (native_plant.py):
  // model_text = riapc.control.native.model_text(model); friction tables empty = frictionless.
  PyPlant(const std::string& model_text, const std::vector<double>& tau_max, const std::vector<double>& viscous,
          const std::vector<double>& coulomb_pos, const std::vector<double>& coulomb_neg, double coulomb_band,
          int substeps, const std::vector<double>& times, const std::vector<std::string>& kinds,
          const std::vector<std::vector<double>>& sizes, const std::vector<double>& durations,
          const std::vector<double>& q0, const std::vector<double>& v0, long max_substeps, double max_step) {
    try {
      std::shared_ptr<const riapc_fmu::Model> model = riapc_fmu::model_from_text(model_text);
      riapc_fmu::PlantConfig cfg;
      cfg.tau_max = tau_max;
      cfg.friction = !viscous.empty();
      cfg.substeps = substeps;
      if (times.size() != kinds.size() || times.size() != sizes.size() || times.size() != durations.size())
        throw std::runtime_error("disturbances: times, kinds, sizes and durations differ in length");
      for (size_t k = 0; k < times.size(); ++k) {
        riapc_fmu::Disturbance d;
        if (!riapc_fmu::parse_disturbance_kind(kinds[k], d.kind)) throw std::runtime_error("kind: unknown disturbance kind " + kinds[k]);
        d.time = times[k];
        d.size = sizes[k];
        d.duration = durations[k];
        cfg.disturbances.push_back(d);
      }
      riapc_fmu::PlantConstants c;
      c.coulomb_band = coulomb_band;
      c.max_substeps = max_substeps;
      c.max_step = max_step;
      c.has_friction = cfg.friction;
      c.viscous = viscous;
      c.coulomb_pos = coulomb_pos;
      c.coulomb_neg = coulomb_neg;
      const int n = riapc_fmu::model_nv(*model);
      need(q0.size(), n, "q0");
      need(v0.size(), n, "v0");
      plant_ = std::make_unique<riapc_fmu::Plant>(model, cfg, c, q0.data(), v0.data());
    } catch (const nb::python_error&) {
      throw;
    } catch (const nb::builtin_exception&) {
      throw;
    } catch (const std::exception& e) {
      throw nb::value_error(e.what());
    }
    n_ = plant_->n();
  }

  int n() const { return n_; }
  bool has_ee() const { return plant_->has_ee(); }
  void reset() { plant_->reset(); }

  // plant.Plant.step: "" on success, else the message, the state left as it was.
  std::string step(const In& tau, double h) {
    need(tau.shape(0), n_, "tau");
    return plant_->step(tau.data(), h);
  }

  double t() const { return plant_->state.t; }
  void set_t(double t) { plant_->state.t = t; }
  bool saturated() const { return plant_->state.saturated; }
  Arr q() const { return copy_out(plant_->state.q.data(), static_cast<size_t>(n_)); }
  Arr v() const { return copy_out(plant_->state.v.data(), static_cast<size_t>(n_)); }
  Arr tau_applied() const { return copy_out(plant_->state.tau_applied.data(), static_cast<size_t>(n_)); }
  std::vector<bool> fired() const { return std::vector<bool>(plant_->state.fired.begin(), plant_->state.fired.end()); }

  nb::tuple measure() const {
    const size_t n = static_cast<size_t>(n_);
    std::vector<double> q(n), qd(n);
    plant_->measure(q.data(), qd.data());
    return nb::make_tuple(copy_out(q.data(), n), copy_out(qd.data(), n));
  }

  // (3,) frame "ee" at the true q [m]; None when the model has no such frame.
  nb::object ee_pos() {
    double e[3];
    if (!plant_->ee_pos(e)) return nb::none();
    return nb::cast(copy_out(e, 3));
  }

  // Every output of the plant FMU in one call (puma560_plant_slave.py _publish): the measured q, qd,
  // the true q, v, tau_applied written into the given arrays, ee_pos too when it has 3 entries
  // (an empty array: not wanted); returns `saturated`.
  bool publish(Out q, Out qd, Out q_true, Out qd_true, Out tau_applied, Out ee) {
    const size_t n = static_cast<size_t>(n_);
    for (const Out* a : {&q, &qd, &q_true, &qd_true, &tau_applied}) need(a->shape(0), n_, "publish");
    if (ee.shape(0) != 0 && ee.shape(0) != 3) throw nb::value_error("publish: ee_pos needs 3 values (or 0)");
    const riapc_fmu::PlantState& s = plant_->state;
    plant_->measure(q.data(), qd.data());
    for (size_t i = 0; i < n; ++i) {
      q_true.data()[i] = s.q[static_cast<Eigen::Index>(i)];
      qd_true.data()[i] = s.v[static_cast<Eigen::Index>(i)];
      tau_applied.data()[i] = s.tau_applied[static_cast<Eigen::Index>(i)];
    }
    if (ee.shape(0) == 3 && !plant_->ee_pos(ee.data())) throw nb::value_error("ee_pos: the model has no 'ee' frame");
    return s.saturated;
  }

  void set_state(double t, const std::vector<double>& q, const std::vector<double>& v, const std::vector<bool>& fired,
                 const std::vector<double>& tau_applied, bool saturated) {
    need(q.size(), n_, "state.q");
    need(v.size(), n_, "state.v");
    need(tau_applied.size(), n_, "state.tau_applied");
    if (fired.size() != plant_->state.fired.size())
      throw nb::value_error(("state.fired: expected " + std::to_string(plant_->state.fired.size()) + " values").c_str());
    riapc_fmu::PlantState& s = plant_->state;
    s.t = t;
    s.q = vec(q);
    s.v = vec(v);
    s.tau_applied = vec(tau_applied);
    for (size_t k = 0; k < fired.size(); ++k) s.fired[k] = fired[k] ? 1 : 0;
    s.saturated = saturated;
  }

 private:
  std::unique_ptr<riapc_fmu::Plant> plant_;
  int n_ = 0;
};

}  // namespace

void riapc_bind_plant(nb::module_& m) {
  nb::class_<PyPlant>(m, "Plant", "The native plant FMU's C++ plant (RK4 + Pinocchio ABA); use riapc.model.native_plant")
      .def(nb::init<const std::string&, const std::vector<double>&, const std::vector<double>&, const std::vector<double>&,
                    const std::vector<double>&, double, int, const std::vector<double>&, const std::vector<std::string>&,
                    const std::vector<std::vector<double>>&, const std::vector<double>&, const std::vector<double>&,
                    const std::vector<double>&, long, double>(),
           "model_text"_a, "tau_max"_a, "viscous"_a, "coulomb_pos"_a, "coulomb_neg"_a, "coulomb_band"_a, "substeps"_a,
           "times"_a, "kinds"_a, "sizes"_a, "durations"_a, "q0"_a, "v0"_a, "max_substeps"_a, "max_step"_a)
      .def("step", &PyPlant::step, "tau"_a.noconvert(), "h"_a)
      .def("reset", &PyPlant::reset)
      .def("measure", &PyPlant::measure)
      .def("ee_pos", &PyPlant::ee_pos)
      .def("publish", &PyPlant::publish, "q"_a.noconvert(), "qd"_a.noconvert(), "q_true"_a.noconvert(),
           "qd_true"_a.noconvert(), "tau_applied"_a.noconvert(), "ee_pos"_a.noconvert())
      .def("set_state", &PyPlant::set_state, "t"_a, "q"_a, "v"_a, "fired"_a, "tau_applied"_a, "saturated"_a)
      .def_prop_rw("t", &PyPlant::t, &PyPlant::set_t)
      .def_prop_ro("q", &PyPlant::q, nb::rv_policy::move)  // a new array each (not a view)
      .def_prop_ro("v", &PyPlant::v, nb::rv_policy::move)
      .def_prop_ro("tau_applied", &PyPlant::tau_applied, nb::rv_policy::move)
      .def_prop_ro("fired", &PyPlant::fired)
      .def_prop_ro("saturated", &PyPlant::saturated)
      .def_prop_ro("n", &PyPlant::n)
      .def_prop_ro("has_ee", &PyPlant::has_ee);
}
