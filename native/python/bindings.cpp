// riapc._native: the Python binding of the C++ core (nanobind).  Thin: every check and every
// number is in the core; this file converts arrays and errors.  The Python side that users see
// is riapc/control/native.py (NativeController), which turns the errors below into riapc.errors.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>

#include <cstring>
#include <memory>
#include <string>

#include "riapc/controller.hpp"
#include "riapc/model_io.hpp"
#include "riapc/riccati.hpp"  // RiccatiError only

namespace nb = nanobind;
using namespace nb::literals;

// ---------------------------------------------------------------- exit order (issue 18)
// The C++ statics of this module (nanobind's registry of its internals among them) are destroyed
// after the interpreter is finalised, never by exit() on its own.  A host that finalises Python from
// its own exit handler (pythonfmu's PyState, destroyed by exit() in a C host) would otherwise run
// Py_FinalizeEx after exit() had already destroyed them (they were registered later, so they run
// first), and nanobind's Py_AtExit leak check would walk its destroyed std::vector: SIGSEGV, the
// host's buffered output lost.  So every static destructor of this shared object is recorded here
// (the hidden __cxa_atexit below binds only this object's references; other libraries keep libc's)
// and run, last registered first, by a Py_AtExit handler installed before nanobind's (at load, so it
// runs after it).  CPython never unloads an extension module, so nothing else ever destroyed them;
// if Python is never finalised they are left to the operating system, as any memory at exit.
namespace {

struct StaticDtor {
  void (*fn)(void*);
  void* obj;
};
constexpr int kMaxStaticDtors = 1024;
StaticDtor static_dtors[kMaxStaticDtors];  // constant-initialised: usable before any dynamic init
int static_dtor_count = 0;

void run_static_dtors() {
  while (static_dtor_count > 0) {
    const StaticDtor d = static_dtors[--static_dtor_count];
    d.fn(d.obj);
  }
}

}  // namespace

extern "C" __attribute__((visibility("hidden"))) int __cxa_atexit(void (*fn)(void*), void* obj, void*) noexcept {
  if (static_dtor_count == kMaxStaticDtors) return 0;  // never destroyed: reclaimed with the process
  static_dtors[static_dtor_count++] = StaticDtor{fn, obj};
  return 0;
}

namespace {
// At load (the interpreter is running the import), before NB_MODULE's init installs nanobind's.
const int static_dtors_installed = Py_AtExit(run_static_dtors);
}  // namespace

namespace {

using Vec = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Mat = nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using Arr = nb::ndarray<nb::numpy, double>;

// A new numpy array (owning a copy) of the given shape.
Arr array(const double* data, std::initializer_list<size_t> shape) {
  size_t count = 1;
  for (size_t s : shape) count *= s;
  double* buf = new double[count];
  std::memcpy(buf, data, count * sizeof(double));
  nb::capsule owner(buf, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  return Arr(buf, shape.size(), shape.begin(), owner);
}

void need(const Vec& v, int n, const char* name) {
  if (static_cast<int>(v.shape(0)) != n)
    throw riapc::InputError(std::string(name) + ": expected " + std::to_string(n) + " values");
}

std::vector<double> copy_vec(nb::handle obj, const char* name) {
  const Vec v = nb::cast<Vec>(obj);
  return std::vector<double>(v.data(), v.data() + v.shape(0));
}

// ---------------------------------------------------------------- the "reference" table <-> numpy
std::shared_ptr<const riapc::Schedule> table_in(nb::object d, const std::shared_ptr<riapc::Reference>& ref) {
  if (d.is_none()) return nullptr;
  auto t = std::make_shared<riapc::Schedule>();
  t->n_samples = ref ? ref->n_samples : 0;
  t->n = ref ? ref->n : 0;
  const auto take = [&](const char* name, std::vector<double>& out) {
    const nb::ndarray<const double, nb::c_contig, nb::device::cpu> a = nb::cast<nb::ndarray<const double, nb::c_contig, nb::device::cpu>>(d[name]);
    out.assign(a.data(), a.data() + a.size());
    return a;
  };
  const auto K = take("K", t->K);
  take("A", t->A);
  take("B", t->B);
  take("residual", t->residual);
  std::vector<double> flagged;
  take("flagged", flagged);
  t->flagged.assign(flagged.begin(), flagged.end());
  t->g = K.ndim() == 4 ? static_cast<int>(K.shape(1)) : 0;
  t->has_P = nb::cast<nb::dict>(d).contains("P");
  if (t->has_P) take("P", t->P);
  return t;
}

nb::object table_out(const std::shared_ptr<const riapc::Schedule>& t) {
  if (!t) return nb::none();
  const size_t N = static_cast<size_t>(t->n_samples), n = static_cast<size_t>(t->n), g = static_cast<size_t>(t->g);
  nb::dict d;
  d["A"] = array(t->A.data(), {N, 2 * n, 2 * n});
  d["B"] = array(t->B.data(), {N, 2 * n, n});
  d["K"] = array(t->K.data(), {N, g, n, 2 * n});
  if (t->has_P) d["P"] = array(t->P.data(), {N, 2 * n, 2 * n});
  d["residual"] = array(t->residual.data(), {N});
  const std::vector<double> flagged(t->flagged.begin(), t->flagged.end());
  d["flagged"] = array(flagged.data(), {N});
  d["seconds"] = t->seconds;
  d["threads"] = t->threads;
  d["bytes"] = t->bytes();
  return d;
}

class Core {
 public:
  Core(const std::string& model_text, const std::string& kind, const std::string& settings_text,
       nb::object ref_q, nb::object ref_qd, nb::object ref_tau, double t0, nb::object table, int threads) {
    const riapc::Settings s = riapc::read_settings_text(settings_text);
    auto lin = riapc::Linearizer::from_text(model_text, s.sample_time, s.discretization);
    std::shared_ptr<riapc::Reference> ref;
    if (!ref_q.is_none()) {
      const Mat q = nb::cast<Mat>(ref_q), qd = nb::cast<Mat>(ref_qd), tau = nb::cast<Mat>(ref_tau);
      ref = std::make_shared<riapc::Reference>();
      ref->t0 = t0;
      ref->h = s.sample_time;
      ref->n_samples = static_cast<int>(q.shape(0));
      ref->n = static_cast<int>(q.shape(1));
      for (const Mat* m : {&qd, &tau})
        if (m->shape(0) != q.shape(0) || m->shape(1) != q.shape(1))
          throw riapc::SettingsFormatError("reference: q, qd and tau must have the same shape");
      if (ref->n_samples < 1) throw riapc::SettingsFormatError("reference: no samples");
      const size_t count = q.shape(0) * q.shape(1);
      ref->q.assign(q.data(), q.data() + count);
      ref->qd.assign(qd.data(), qd.data() + count);
      ref->tau.assign(tau.data(), tau.data() + count);
    }
    core_ = riapc::make_controller(riapc::parse_kind(kind), lin, s, ref, table_in(table, ref), threads);
    lin_ = lin;
    n_ = core_->n();
  }

  nb::tuple result() const {
    const riapc::StepResult& r = r_;
    const size_t n = static_cast<size_t>(n_);
    return nb::make_tuple(array(r.tau.data(), {n}), r.alpha, r.rho, r.feasible, array(r.tau_feedback.data(), {n}),
                          array(r.tau_robust.data(), {n}), array(r.tau_nominal.data(), {n}), r.violation,
                          r.exact_gains, r.gain_iterations, r.gain_residual, r.gain_flagged);
  }

  nb::tuple step(double t, const Vec& q, const Vec& qd) {
    need(q, n_, "q");
    need(qd, n_, "qd");
    {
      nb::gil_scoped_release release;
      core_->step(t, q.data(), qd.data(), r_);
    }
    return result();
  }

  nb::tuple step_sample(long k, const Vec& q, const Vec& qd) {
    need(q, n_, "q");
    need(qd, n_, "qd");
    {
      nb::gil_scoped_release release;
      core_->step_sample(k, q.data(), qd.data(), r_);
    }
    return result();
  }

  nb::tuple step_external(const Vec& q, const Vec& qd, const Vec& qr, const Vec& qdr, const Vec& qddr) {
    need(q, n_, "q");
    need(qd, n_, "qd");
    need(qr, n_, "q_ref");
    need(qdr, n_, "qd_ref");
    need(qddr, n_, "qdd_ref");
    {
      nb::gil_scoped_release release;
      core_->step_external(q.data(), qd.data(), qr.data(), qdr.data(), qddr.data(), r_);
    }
    return result();
  }

  void reset() { core_->reset(); }

  nb::dict get_state() const {
    const riapc::State st = core_->get_state();
    const size_t n = static_cast<size_t>(n_), g = static_cast<size_t>(core_->gains());
    nb::dict d;
    d["steps"] = st.steps;
    d["rho"] = st.rho;
    d["alpha"] = st.alpha;
    d["have_previous"] = st.have_previous;
    d["tau_fb_prev"] = array(st.tau_fb_prev.data(), {n});
    d["dxi_drho_prev"] = array(st.dxi_drho_prev.data(), {2 * n});
    d["dtau_drho_prev"] = array(st.dtau_drho_prev.data(), {n});
    d["P"] = array(st.P.data(), {g, 2 * n, 2 * n});
    d["K"] = array(st.K.data(), {g, n, 2 * n});
    d["A"] = array(st.A.data(), {2 * n, 2 * n});
    d["B"] = array(st.B.data(), {2 * n, n});
    d["exact_solves"] = st.exact_solves;
    d["doublings"] = st.doublings;
    d["gain_residual"] = st.gain_residual;
    d["gain_flagged"] = st.gain_flagged;
    d["flagged_updates"] = st.flagged_updates;
    return d;
  }

  // d: the fields of a ControllerState, arrays already float64 and C-contiguous (native.py).
  void set_state(nb::dict d) {
    riapc::State st;
    st.steps = nb::cast<long>(d["steps"]);
    st.rho = nb::cast<double>(d["rho"]);
    st.alpha = nb::cast<double>(d["alpha"]);
    st.have_previous = nb::cast<bool>(d["have_previous"]);
    st.tau_fb_prev = copy_vec(d["tau_fb_prev"], "tau_fb_prev");
    st.dxi_drho_prev = copy_vec(d["dxi_drho_prev"], "dxi_drho_prev");
    st.dtau_drho_prev = copy_vec(d["dtau_drho_prev"], "dtau_drho_prev");
    st.P = copy_vec(d["P"], "P");
    st.K = copy_vec(d["K"], "K");
    st.A = copy_vec(d["A"], "A");
    st.B = copy_vec(d["B"], "B");
    st.exact_solves = nb::cast<long>(d["exact_solves"]);
    st.doublings = nb::cast<long>(d["doublings"]);
    st.gain_residual = nb::cast<double>(d["gain_residual"]);
    st.gain_flagged = nb::cast<bool>(d["gain_flagged"]);
    st.flagged_updates = nb::cast<long>(d["flagged_updates"]);
    core_->set_state(st);
  }

  // (A, B) of the discrete linearisation at (q, v, tau), for tests against linearize.py.
  nb::tuple linearize(const Vec& q, const Vec& v, const Vec& tau) {
    need(q, n_, "q");
    need(v, n_, "v");
    need(tau, n_, "tau");
    Eigen::MatrixXd A(2 * n_, 2 * n_), B(2 * n_, n_);
    lin_->discrete(q.data(), v.data(), tau.data(), A, B);
    const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> Ar = A, Br = B;
    const size_t n = static_cast<size_t>(n_);
    return nb::make_tuple(array(Ar.data(), {2 * n, 2 * n}), array(Br.data(), {2 * n, n}));
  }

  int n() const { return n_; }
  int g() const { return core_->gains(); }

  // linearization = "reference": the table in use as numpy arrays (riapc/control/schedule.py
  // Schedule.arrays()), its wall time and thread count; None with "state".
  nb::object table() const { return table_out(core_->schedule()); }

  // The table's summary without copying it: {"seconds", "threads", "bytes", "steps"}; None with "state".
  nb::object table_info() const {
    const auto t = core_->schedule();
    if (!t) return nb::none();
    nb::dict d;
    d["seconds"] = t->seconds;
    d["threads"] = t->threads;
    d["bytes"] = t->bytes();
    d["steps"] = t->n_samples;
    return d;
  }

 private:
  std::unique_ptr<riapc::Controller> core_;
  std::shared_ptr<riapc::Linearizer> lin_;
  riapc::StepResult r_;
  int n_ = 0;
};

// The DARE by the SDA (the first-step solver), for tests against scipy: P (nx, nx).
Arr sda(const Mat& A, const Mat& B, const Vec& q, const Vec& r) {
  const int nx = static_cast<int>(A.shape(0)), nu = static_cast<int>(B.shape(1));
  if (A.shape(1) != A.shape(0) || B.shape(0) != A.shape(0) || static_cast<int>(q.shape(0)) != nx ||
      static_cast<int>(r.shape(0)) != nu)
    throw riapc::InputError("sda_dare: A (nx, nx), B (nx, nu), q (nx), r (nu)");
  std::vector<double> X(static_cast<size_t>(nx) * nx);
  riapc::sda_dare_rowmajor(nx, nu, A.data(), B.data(), q.data(), r.data(), X.data());
  return array(X.data(), {static_cast<size_t>(nx), static_cast<size_t>(nx)});
}

}  // namespace

void riapc_bind_plant(nb::module_& m);  // plant_bindings.cpp: riapc._native.Plant

NB_MODULE(_native, m) {
  m.doc() = "riapc's compiled controller core (C++17, Eigen, Pinocchio); use riapc.control.native";
  nb::exception<riapc::InputError>(m, "InputError", PyExc_ValueError);
  nb::exception<riapc::RiccatiError>(m, "RiccatiError", PyExc_ValueError);
  nb::exception<riapc::SettingsFormatError>(m, "SettingsFormatError", PyExc_ValueError);
  nb::exception<riapc::ModelFormatError>(m, "ModelFormatError", PyExc_ValueError);

  nb::class_<Core>(m, "Core")
      .def(nb::init<const std::string&, const std::string&, const std::string&, nb::object, nb::object, nb::object,
                    double, nb::object, int>(),
           "model_text"_a, "kind"_a, "settings_text"_a, "ref_q"_a.none(), "ref_qd"_a.none(), "ref_tau"_a.none(),
           "t0"_a, "table"_a.none() = nb::none(), "threads"_a = 0)
      .def("step", &Core::step, "t"_a, "q"_a.noconvert(), "qd"_a.noconvert())
      .def("step_sample", &Core::step_sample, "k"_a, "q"_a.noconvert(), "qd"_a.noconvert())
      .def("step_external", &Core::step_external, "q"_a.noconvert(), "qd"_a.noconvert(), "q_ref"_a.noconvert(),
           "qd_ref"_a.noconvert(), "qdd_ref"_a.noconvert())
      .def("reset", &Core::reset)
      .def("get_state", &Core::get_state)
      .def("set_state", &Core::set_state)
      .def("linearize", &Core::linearize)
      .def("table", &Core::table)
      .def("table_info", &Core::table_info)
      .def_prop_ro("n", &Core::n)
      .def_prop_ro("g", &Core::g);
  m.def("sda_dare", &sda, "A"_a, "B"_a, "q"_a, "r"_a);
  riapc_bind_plant(m);
  nb::dict info;
  info["pinocchio"] = PINOCCHIO_VERSION_BUILT;
  info["eigen"] = std::to_string(EIGEN_WORLD_VERSION) + "." + std::to_string(EIGEN_MAJOR_VERSION) + "." +
                  std::to_string(EIGEN_MINOR_VERSION);
  info["simd"] = Eigen::SimdInstructionSetsInUse();
  info["arch"] = RIAPC_ARCH;
  info["compiler"] = __VERSION__;
  std::string sizes;
  for (int k : riapc::fixed_sizes()) sizes += (sizes.empty() ? "" : ",") + std::to_string(k);
  info["fixed_sizes"] = sizes;
  m.attr("build_info") = info;
  // The table's chunk length (riapc/control/schedule.py CHUNK takes it from here).
  m.attr("SCHEDULE_CHUNK") = riapc::Schedule::kChunk;
}
