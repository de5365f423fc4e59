// The complete control step of LQ, LQ+robust, IAPC and RIAPC (paper sections 3-5), one call.
// Mirrors riapc/control/controllers.py (Controller.step / update_model) equation by equation;
// the implementation (controller.cpp) cites the numpy function and the paper's equation at every
// stage.  No Python, no Pinocchio in this header: the native FMU (issue 13) includes it as is.
#pragma once

#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "riapc/linearizer.hpp"
#include "riapc/settings.hpp"

namespace riapc {

/// A measured state, reference sample or state blob with the wrong size or a non-finite value
/// (riapc.errors.ControllerInputError in Python); the message names the input.
struct InputError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

/// The built-in reference, sampled at h (riapc.model.reference.Reference): row-major (N, n).
struct Reference {
  double t0 = 0.0;  // time of sample 0 [s]
  double h = 0.001;  // [s]
  int n_samples = 0;
  int n = 0;
  std::vector<double> q, qd, tau;  // [rad], [rad/s], tau_N [N m]
  /// Reference.index: nearest sample, clipped: min(max(rint((t - t0) / h), 0), N - 1).
  long index(double t) const;
  /// ControllerBase._sample: inside [t0 - h/2, t_end + h/2], else InputError (never a clip).
  long sample(double t) const;
};

/// What one step reports (controllers.py StepInfo, without the wall time).
struct StepResult {
  std::vector<double> tau;       // (n) commanded torque [N m] (not saturated)
  double alpha = 0.0;            // interpolation parameter of (8)
  double rho = 0.0;              // rho_k [N m]
  bool feasible = true;          // the LP (11) had a feasible alpha
  std::vector<double> tau_feedback;  // (n) (1-alpha) tau_LQ + alpha tau_ML [N m]
  std::vector<double> tau_robust;    // (n) robust term (12) [N m]
  std::vector<double> tau_nominal;   // (n) tau_N,k [N m]
  double violation = 0.0;        // LP violation at alpha (NaN without the LP)
  bool exact_gains = false;      // this step solved the DAREs from scratch (first update after a reset,
                                 // or the restart after a failed warm Newton step)
  int gain_iterations = 0;       // warm Newton-Kleinman steps of this step's gain update
  double gain_residual = 0.0;    // relative DARE residual of the gains in use (max over LQ, ML)
  bool gain_flagged = false;     // the gains in use missed gain_tolerance (cap reached, or a step failed)
};

/// The complete mutable state (controllers.py ControllerState), row-major arrays.
struct State {
  long steps = 0;
  double rho = 0.0;
  double alpha = 0.0;
  bool have_previous = false;
  std::vector<double> tau_fb_prev;     // (n)
  std::vector<double> dxi_drho_prev;   // (2n)
  std::vector<double> dtau_drho_prev;  // (n)
  std::vector<double> P;               // (g, 2n, 2n)
  std::vector<double> K;               // (g, n, 2n)
  std::vector<double> A;               // (2n, 2n)
  std::vector<double> B;               // (2n, n)
  long exact_solves = 0;
  long doublings = 0;
  double gain_residual = 0.0;
  bool gain_flagged = false;
  long flagged_updates = 0;
};

/// linearization = "reference" (riapc/control/schedule.py): the discrete model and the gains at
/// every reference sample, computed before the run; row k of each array, row-major:
/// A (N, 2n, 2n), B (N, 2n, n), K (N, g, n, 2n), P (N, 2n, 2n) [the LQ solution, only with the
/// riccati sliding surface], residual (N), flagged (N).
struct Schedule {
  /// Samples per chunk: fixed boundaries, each chunk starting with the exact DARE (schedule.py CHUNK).
  static constexpr long kChunk = 256;
  long n_samples = 0;
  int n = 0, g = 1;
  bool has_P = false;
  std::vector<double> A, B, K, P, residual;
  std::vector<unsigned char> flagged;
  double seconds = 0.0;  // wall time of the computation [s] (0 for a table given from outside)
  int threads = 0;       // threads that computed it
  std::size_t bytes() const {
    return sizeof(double) * (A.size() + B.size() + K.size() + P.size() + residual.size()) + flagged.size();
  }
};

class Controller {
 public:
  virtual ~Controller() = default;
  virtual int n() const = 0;
  virtual int gains() const = 0;  // g: 1 = [LQ], 2 = [LQ, ML]
  virtual Kind kind() const = 0;
  virtual const Settings& settings() const = 0;
  virtual bool has_reference() const = 0;
  virtual const Reference& reference() const = 0;

  /// Back to the state before the first step (rho = rho_start).
  virtual void reset() = 0;
  /// One step at time t [s] on the built-in reference (q [rad], qd [rad/s], n values each).
  virtual void step(double t, const double* q, const double* qd, StepResult& out) = 0;
  /// One step at the built-in reference's sample k (the caller did the indexing).
  virtual void step_sample(long k, const double* q, const double* qd, StepResult& out) = 0;
  /// One step on an external sample (q_ref [rad], qd_ref [rad/s], qdd_ref [rad/s^2]); its nominal
  /// torque is RNEA on the controller's model, used for every j.
  virtual void step_external(const double* q, const double* qd, const double* q_ref, const double* qd_ref,
                             const double* qdd_ref, StepResult& out) = 0;
  /// The "reference" table in use (null with linearization = "state").
  virtual std::shared_ptr<const Schedule> schedule() const = 0;
  /// The state into ``st``, reusing its vectors' capacity (no allocation once ``st`` has the sizes:
  /// the FMU's fmi2DoStep keeps one State for its undo).
  virtual void get_state(State& st) const = 0;
  State get_state() const {
    State st;
    get_state(st);
    return st;
  }
  /// Throws InputError when the state belongs to a controller of another kind or size.
  virtual void set_state(const State& s) = 0;
};

/// A controller on a shared linearizer (the model), settings and optional built-in reference.
/// Picks a fixed-size instantiation for the common joint counts, a dynamic one otherwise.
/// With settings.linearization_reference the table is ``table`` (checked against the reference and
/// the controller's sizes) or, when null, computed along the reference on ``threads`` threads (0: one
/// per hardware thread); the result does not depend on the thread count (fixed chunks).
std::unique_ptr<Controller> make_controller(Kind kind, std::shared_ptr<Linearizer> linearizer,
                                            const Settings& settings, std::shared_ptr<const Reference> reference,
                                            std::shared_ptr<const Schedule> table = nullptr, int threads = 0);

/// The joint counts with a fixed-size (stack, unrolled) instantiation.
std::vector<int> fixed_sizes();

/// The first-step DARE solver (riccati.hpp sda_dare) on row-major arrays, for tests against scipy:
/// A (nx, nx), B (nx, nu), diag(Q) q (nx), diag(R) r (nu) -> X (nx, nx).  Throws RiccatiError.
void sda_dare_rowmajor(int nx, int nu, const double* A, const double* B, const double* q, const double* r, double* X);

}  // namespace riapc
