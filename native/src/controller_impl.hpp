// The control step, mirroring riapc/control/perturbation.py (Controller._step), gains.py
// (GainUpdater.update), riccati.py, interpolation.py and robust.py equation by equation.  Read it
// next to the numpy reference: every block below names the numpy function it mirrors and the
// paper's equation.  Notation (docs/glossary.md): x~ = x - x_N (deviation, eq. 7's state),
// xi = -x~, u = -K x~ (feedback), Phi = A - B K, stacked state order x = [q; v].
//
// Matrix products are prod(a, b) (riccati.hpp): Eigen's coefficient-based kernel for the fixed
// sizes, its GEMM for the dynamic ones, whichever is faster.
//
// A class template over the joint count N (Eigen fixed sizes: no heap, unrolled products) or
// Eigen::Dynamic; each instantiation is its own translation unit (controller_n*.cpp) so that
// they compile in parallel.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#include "riapc/controller.hpp"
#include "riapc/interpolation.hpp"
#include "riapc/riccati.hpp"
#include "controller_factories.hpp"

namespace riapc {
namespace impl {

template <int N>
struct Dims {
  static constexpr int NX = (N == Eigen::Dynamic) ? Eigen::Dynamic : 2 * N;
  using MX = Eigen::Matrix<double, NX, NX>;
  using MXU = Eigen::Matrix<double, NX, N>;
  using MUX = Eigen::Matrix<double, N, NX>;
  using MU = Eigen::Matrix<double, N, N>;
  using VX = Eigen::Matrix<double, NX, 1>;
  using VU = Eigen::Matrix<double, N, 1>;
};

inline void check_finite(const double* x, int n, const char* name) {
  for (int i = 0; i < n; ++i)
    if (!std::isfinite(x[i])) throw InputError(std::string(name) + ": non-finite value");
}

// Row-major (rows, cols) buffer <-> Eigen matrix (Eigen is column-major).
template <class M>
void to_rowmajor(const M& m, double* out) {
  for (Eigen::Index i = 0; i < m.rows(); ++i)
    for (Eigen::Index j = 0; j < m.cols(); ++j) out[i * m.cols() + j] = m(i, j);
}
template <class M>
void from_rowmajor(const double* in, M& m) {
  for (Eigen::Index i = 0; i < m.rows(); ++i)
    for (Eigen::Index j = 0; j < m.cols(); ++j) m(i, j) = in[i * m.cols() + j];
}

// Ask the cache for count doubles from p on (one request per 64-byte line); no effect on the numbers.
inline void prefetch(const double* p, long count) {
  for (long i = 0; i < count; i += 8) __builtin_prefetch(p + i);
}

template <int N>
class ControllerImpl final : public Controller {
  using D = Dims<N>;
  using MX = typename D::MX;
  using MXU = typename D::MXU;
  using MUX = typename D::MUX;
  using MU = typename D::MU;
  using VX = typename D::VX;
  using VU = typename D::VU;

 public:
  ControllerImpl(Kind kind, std::shared_ptr<Linearizer> lin, const Settings& s, std::shared_ptr<const Reference> ref,
                 std::shared_ptr<const Schedule> table = nullptr)
      : kind_(kind), s_(s), lin_(std::move(lin)), ref_(std::move(ref)), table_(std::move(table)), n_(lin_->nv()),
        nx_(2 * n_) {
    s_.validate();
    if (s_.n() != n_)
      throw SettingsFormatError("tau_max: settings are sized for " + std::to_string(s_.n()) +
                                " joints but the model has " + std::to_string(n_));
    if (lin_->nq() != n_) throw SettingsFormatError("model: nq != nv (continuous joints) is not supported");
    if (ref_ && ref_->n != n_) throw SettingsFormatError("reference: has another joint count than the model");
    if (s_.linearization_reference != static_cast<bool>(table_))
      throw SettingsFormatError("linearization: 'reference' needs its table (make_controller computes it)");
    interpolate_ = kind == Kind::iapc || kind == Kind::riapc;
    use_robust_ = kind == Kind::lq_robust || kind == Kind::riapc;
    g_ = interpolate_ ? 2 : 1;
    if (table_) check_table(*table_);
    nc_ = s_.horizon;
    J_ = nc_ + 1;
    const Eigen::Map<const Eigen::VectorXd> V(s_.state_weight.data(), nx_);
    const Eigen::Map<const Eigen::VectorXd> W(s_.input_weight.data(), n_);
    // controllers.py __init__: Q = [V, ml_state_factor V], R = [W, ml_input_factor W] (diagonal).
    qd_[0] = V;
    rd_[0] = W;
    qd_[1] = s_.ml_state_factor * V;
    rd_[1] = s_.ml_input_factor * W;
    // The LP's bounds, tightened by a relative 1e-9 (controllers.py: an active row's round-off
    // must not put the commanded torque a few ulps past tau_M).
    tau_max_.resize(n_);
    dq_max_.resize(n_);
    for (int i = 0; i < n_; ++i) {
      tau_max_[i] = s_.tau_max[i] * (1.0 - 1e-9);
      dq_max_[i] = s_.dq_max[i] * (1.0 - 1e-9);
    }
    scales_ = row_scales(J_, n_, tau_max_.data(), dq_max_.data());
    rw_ = Eigen::Map<const Eigen::VectorXd>(s_.robust_weight.data(), nx_);
    qad_ = Eigen::Map<const Eigen::VectorXd>(s_.adapt_state_weight.data(), nx_);
    rad_ = Eigen::Map<const Eigen::VectorXd>(s_.adapt_input_weight.data(), n_);
    // Workspaces.
    x_.resize(nx_);
    for (int k = 0; k < 2; ++k) {
      Phi_[k].resize(nx_, nx_);
      Phi0_[k].resize(nx_, nx_);
      Pn_[k].resize(nx_, nx_);
      P0_[k].resize(nx_, nx_);
      Sd_[k].resize(nx_, nx_);
      K0_[k].resize(n_, nx_);
      F_[k].resize(nx_, nx_);
      T_[k].resize(nx_, nx_);
      Kn_[k].resize(n_, nx_);
      BtPA_[k].resize(n_, nx_);
      P_[k].resize(nx_, nx_);
      K_[k].resize(n_, nx_);
      X_[k].assign(static_cast<std::size_t>(J_), VX(nx_));
    }
    A_.resize(nx_, nx_);
    B_.resize(nx_, n_);
    W1_.resize(nx_, nx_);
    W2_.resize(nx_, nx_);
    BtP_.resize(n_, nx_);
    RK_.resize(n_, nx_);
    Kw_.resize(n_, nx_);
    G_.resize(n_, n_);
    tau_fb_prev_.resize(n_);
    dtau_drho_prev_.resize(n_);
    dxi_drho_prev_.resize(nx_);
    u_lq_.resize(static_cast<std::size_t>(J_ * n_));
    u_ml_.resize(u_lq_.size());
    q_lq_.resize(static_cast<std::size_t>(nc_ * n_));
    q_ml_.resize(q_lq_.size());
    tau_pred_.resize(u_lq_.size());
    tau_window_.resize(u_lq_.size());
    q_ref_.resize(n_);
    v_ref_.resize(n_);
    tau_ref_.resize(n_);
    reset();
  }

  int n() const override { return n_; }
  int gains() const override { return g_; }
  Kind kind() const override { return kind_; }
  const Settings& settings() const override { return s_; }
  bool has_reference() const override { return static_cast<bool>(ref_); }
  const Reference& reference() const override {
    if (!ref_) throw InputError("ref: this controller has no built-in reference; pass ref=(q, qd, qdd)");
    return *ref_;
  }

  // controllers.py Controller.reset
  void reset() override {
    steps_ = 0;
    rho_ = s_.rho_start;
    alpha_ = 0.0;
    have_previous_ = false;
    tau_fb_prev_.setZero();
    dxi_drho_prev_.setZero();
    dtau_drho_prev_.setZero();
    for (int k = 0; k < 2; ++k) {
      P_[k].setZero();
      K_[k].setZero();
      Phi_[k].setZero();
    }
    A_.setZero();
    B_.setZero();
    exact_solves_ = 0;
    doublings_ = 0;
    gain_residual_ = 0.0;
    gain_flagged_ = false;
    flagged_updates_ = 0;
  }

  std::shared_ptr<const Schedule> schedule() const override { return table_; }

  // One row of a "reference" table (schedule_impl.hpp): this controller's own gain update
  // (update_model, the bounded step) at the reference sample (q, v, tau), written into row k.  The
  // caller resets the controller at each chunk's first sample (the exact DARE there).
  void table_row(const double* q, const double* v, const double* tau, Schedule& t, long k) {
    const GainReport rep = update_model(q, v, tau);
    const long nx2 = static_cast<long>(nx_) * nx_, nxu = static_cast<long>(nx_) * n_;
    to_rowmajor(A_, t.A.data() + k * nx2);
    to_rowmajor(B_, t.B.data() + k * nxu);
    for (int i = 0; i < g_; ++i) to_rowmajor(K_[i], t.K.data() + (k * g_ + i) * nxu);
    if (t.has_P) to_rowmajor(P_[0], t.P.data() + k * nx2);
    t.residual[k] = rep.residual;
    t.flagged[k] = rep.flagged ? 1 : 0;
  }

  using Controller::get_state;
  void get_state(State& st) const override {
    st.steps = steps_;
    st.rho = rho_;
    st.alpha = alpha_;
    st.have_previous = have_previous_;
    st.tau_fb_prev.assign(tau_fb_prev_.data(), tau_fb_prev_.data() + n_);
    st.dxi_drho_prev.assign(dxi_drho_prev_.data(), dxi_drho_prev_.data() + nx_);
    st.dtau_drho_prev.assign(dtau_drho_prev_.data(), dtau_drho_prev_.data() + n_);
    st.P.resize(static_cast<std::size_t>(g_ * nx_ * nx_));
    st.K.resize(static_cast<std::size_t>(g_ * n_ * nx_));
    for (int k = 0; k < g_; ++k) {
      to_rowmajor(P_[k], st.P.data() + k * nx_ * nx_);
      to_rowmajor(K_[k], st.K.data() + k * n_ * nx_);
    }
    st.A.resize(static_cast<std::size_t>(nx_ * nx_));
    st.B.resize(static_cast<std::size_t>(nx_ * n_));
    to_rowmajor(A_, st.A.data());
    to_rowmajor(B_, st.B.data());
    st.exact_solves = exact_solves_;
    st.doublings = doublings_;
    st.gain_residual = gain_residual_;
    st.gain_flagged = gain_flagged_;
    st.flagged_updates = flagged_updates_;
  }

  // controllers.py Controller.set_state: the held Phi is recomputed as A - B K (same expression
  // as the update's, so that a restored state continues to the bit).
  void set_state(const State& st) override {
    const auto sz = [](const std::vector<double>& v) { return static_cast<long>(v.size()); };
    if (sz(st.K) != g_ * n_ * nx_ || sz(st.P) != g_ * nx_ * nx_ || sz(st.A) != nx_ * nx_ || sz(st.B) != nx_ * n_ ||
        sz(st.tau_fb_prev) != n_ || sz(st.dtau_drho_prev) != n_ || sz(st.dxi_drho_prev) != nx_)
      throw InputError("state: it belongs to a controller of another kind or size");
    steps_ = st.steps;
    rho_ = st.rho;
    alpha_ = st.alpha;
    have_previous_ = st.have_previous;
    tau_fb_prev_ = Eigen::Map<const VU>(st.tau_fb_prev.data(), n_);
    dxi_drho_prev_ = Eigen::Map<const VX>(st.dxi_drho_prev.data(), nx_);
    dtau_drho_prev_ = Eigen::Map<const VU>(st.dtau_drho_prev.data(), n_);
    for (int k = 0; k < g_; ++k) {
      from_rowmajor(st.P.data() + k * nx_ * nx_, P_[k]);
      from_rowmajor(st.K.data() + k * n_ * nx_, K_[k]);
    }
    from_rowmajor(st.A.data(), A_);
    from_rowmajor(st.B.data(), B_);
    exact_solves_ = st.exact_solves;
    doublings_ = st.doublings;
    gain_residual_ = st.gain_residual;
    gain_flagged_ = st.gain_flagged;
    flagged_updates_ = st.flagged_updates;
    for (int k = 0; k < g_; ++k) closed_loop(k);
  }

  // ---------------------------------------------------------------- step entry points
  // controllers.py Controller.step, reference part: sample k of the built-in reference, the
  // look-ahead window tau_N(k+j), j = 0..n_c, the last sample repeated past the end.
  void step(double t, const double* q, const double* qd, StepResult& out) override {
    step_sample(reference().sample(t), q, qd, out);
  }

  void step_sample(long k, const double* q, const double* qd, StepResult& out) override {
    const Reference& r = reference();
    if (k < 0 || k >= r.n_samples) throw InputError("t: sample index outside the reference");
    check_finite(q, n_, "q");
    check_finite(qd, n_, "qd");
    const double* tau_n = r.tau.data() + k * n_;
    const double* window = tau_n;
    int stride = 0;
    if (s_.lookahead) {
      stride = n_;
      if (k + J_ > r.n_samples) {  // past the end: repeat the last sample
        for (int j = 0; j < J_; ++j) {
          const long kk = std::min<long>(k + j, r.n_samples - 1);
          std::memcpy(tau_window_.data() + j * n_, r.tau.data() + kk * n_, sizeof(double) * n_);
        }
        window = tau_window_.data();
      }
    }
    k_ = k;
    run(q, qd, r.q.data() + k * n_, r.qd.data() + k * n_, tau_n, window, stride, out);
  }

  void step_external(const double* q, const double* qd, const double* q_ref, const double* qd_ref,
                     const double* qdd_ref, StepResult& out) override {
    if (table_)
      throw InputError("ref: linearization = 'reference' reads its gains along the built-in reference; an external "
                       "reference sample needs linearization = 'state'");
    check_finite(q, n_, "q");
    check_finite(qd, n_, "qd");
    check_finite(q_ref, n_, "q_ref");
    check_finite(qd_ref, n_, "qd_ref");
    check_finite(qdd_ref, n_, "qdd_ref");
    // controllers.py: tau_n = pin.rnea(model, data, q_n, v_n, a_n), used for every j.
    std::memcpy(q_ref_.data(), q_ref, sizeof(double) * n_);
    std::memcpy(v_ref_.data(), qd_ref, sizeof(double) * n_);
    lin_->rnea(q_ref, qd_ref, qdd_ref, tau_ref_.data());
    run(q, qd, q_ref_.data(), v_ref_.data(), tau_ref_.data(), tau_ref_.data(), 0, out);
  }

 private:
  // Phi_k = A - B K_k (controllers.py: np.subtract(A, B @ K, out=Phi)); one expression, used by
  // the update and by set_state.
  void closed_loop(int k) {
    Phi_[k] = A_;
    Phi_[k].noalias() -= prod(B_, K_[k]);
  }

  // riccati.lq_gain with this controller's workspaces; false when R + B^T P B is not positive
  // definite (numpy: LinAlgError).
  bool gain(const MX& P, int k, MUX& K, MUX& BtPA) {
    BtP_.noalias() = prod(B_.transpose(), P);
    BtPA.noalias() = prod(BtP_, A_);
    G_.noalias() = prod(BtP_, B_);
    G_.diagonal() += rd_[k];
    K = BtPA;
    if (!chol_solve(G_, K)) return false;
    return K.allFinite();
  }

  // riccati.newton_step on the problems sel[0..m) (batched: one shared doubling count):
  //   K0 = (R + B^T P B)^-1 B^T P A,  Phi0 = A - B K0,  P+ = Phi0^T P+ Phi0 + Q + K0^T R K0,
  //   K+ = (R + B^T P+ B)^-1 B^T P+ A,  residual of the DARE at P+.
  // Reads P_ (the start), writes Pn_, Kn_, res; false when a gain solve fails (numpy:
  // LinAlgError); throws RiccatiError when a closed loop is not Schur stable.
  bool newton_step(const int* sel, int m, double* res, int min_iter, int& doublings) {
    for (int i = 0; i < m; ++i) {
      const int k = sel[i];
      if (!gain(P_[k], k, Kn_[k], BtPA_[k])) return false;
      Phi0_[i] = A_;
      Phi0_[i].noalias() -= prod(B_, Kn_[k]);
      RK_.noalias() = rd_[k].asDiagonal() * Kn_[k];
      Sd_[i].noalias() = prod(Kn_[k].transpose(), RK_);  // S = Q + K0^T R K0
      Sd_[i].diagonal() += qd_[k];
    }
    doublings = lyapunov_doubling(m, Phi0_, Sd_, F_, T_, min_iter);
    for (int i = 0; i < m; ++i) {
      const int k = sel[i];
      Pn_[k] = Sd_[i];
      if (!gain(Pn_[k], k, Kn_[k], BtPA_[k])) return false;
      res[k] = dare_residual(A_, Pn_[k], qd_[k], BtPA_[k], Kn_[k], W1_, W2_);
    }
    return true;
  }

  // riccati.dare_residual (K recomputed from P), for the start gains.
  double residual_of(int k) {
    if (!gain(P_[k], k, Kw_, BtPA_[k])) return std::numeric_limits<double>::quiet_NaN();
    return dare_residual(A_, P_[k], qd_[k], BtPA_[k], Kw_, W1_, W2_);
  }

  struct GainReport {
    bool exact;
    int iterations;
    double residual;
    bool flagged;
  };

  // gains.py GainUpdater.update (steps 3-5, the bounded step, docs/derivations.md section 6):
  // linearise at the measured state (eq. 7; Pinocchio's ABA derivatives, Euler or ZOH); the start
  // P^(0): the exact DARE on the first update after a reset (numpy: scipy's QZ; here the SDA),
  // else the held P of the previous update; then up to newton_max_iterations batched warm
  // Newton-Kleinman steps on the problems whose residual is not yet <= gain_tolerance (a warm
  // update always takes one); a failed warm step restarts its problems from the exact DARE (once
  // per update); a failed step after that (or a failed restart) keeps its problems' start gains and
  // flags the update, as does the cap with a residual above the tolerance.  Phi_i = A - B K_i.
  GainReport update_model(const double* q, const double* v, const double* tau_n) {
    lin_->discrete(q, v, tau_n, A_, B_);
    const double inf = std::numeric_limits<double>::infinity();
    double res[2] = {inf, inf};
    const bool exact = exact_solves_ == 0;  // no warm start yet: the one exact solve
    if (exact) {
      for (int k = 0; k < g_; ++k) {
        sda_dare(A_, B_, qd_[k], rd_[k], P_[k]);
        if (!gain(P_[k], k, K_[k], BtPA_[k]))
          throw RiccatiError("DARE has no stabilising solution: R + B^T P B is not positive definite");
        res[k] = dare_residual(A_, P_[k], qd_[k], BtPA_[k], K_[k], W1_, W2_);
      }
      ++exact_solves_;
    }
    for (int k = 0; k < g_; ++k) {
      P0_[k] = P_[k];
      K0_[k] = K_[k];
    }
    bool active[2] = {!(res[0] <= s_.gain_tolerance), g_ > 1 && !(res[1] <= s_.gain_tolerance)};
    bool failed = false;
    bool restarted = exact;  // the exact restart below: at most once per update, never after the exact start
    bool restart = false;    // it was made
    int iterations = 0;
    while (iterations < s_.newton_max_iter && (active[0] || active[1])) {
      int sel[2], m = 0;
      for (int k = 0; k < g_; ++k)
        if (active[k]) sel[m++] = k;
      double r[2] = {inf, inf};
      int doublings = 0;
      bool ok;
      try {
        ok = newton_step(sel, m, r, std::max<int>(static_cast<int>(doublings_) - 1, 0), doublings);
      } catch (const RiccatiError&) {
        ok = false;
      }
      if (!ok && !restarted) {
        // A - B K_i is not Schur stable (or singular): the warm start no longer stabilises (A, B).
        // Once per update, these problems restart from the exact DARE (the SDA, as after a reset);
        // if that fails too, or a later step fails, they keep their start gains (gains.py).
        restarted = true;
        bool solved = true;
        for (int i = 0; i < m && solved; ++i) {
          const int k = sel[i];
          try {
            sda_dare(A_, B_, qd_[k], rd_[k], Pn_[k]);
          } catch (const RiccatiError&) {
            solved = false;
            break;
          }
          solved = gain(Pn_[k], k, Kn_[k], BtPA_[k]);
          if (solved) r[k] = dare_residual(A_, Pn_[k], qd_[k], BtPA_[k], Kn_[k], W1_, W2_);
        }
        if (solved) {
          ++exact_solves_;
          restart = true;
          for (int i = 0; i < m; ++i) {
            const int k = sel[i];
            P_[k] = P0_[k] = Pn_[k];
            K_[k] = K0_[k] = Kn_[k];
            res[k] = r[k];
            active[k] = !(r[k] <= s_.gain_tolerance);
          }
          continue;
        }
      }
      if (!ok) {
        // Keep the start gains of these problems.
        for (int i = 0; i < m; ++i) {
          const int k = sel[i];
          P_[k] = P0_[k];
          K_[k] = K0_[k];
          res[k] = residual_of(k);
        }
        failed = true;
        break;
      }
      doublings_ = doublings;
      ++iterations;
      for (int i = 0; i < m; ++i) {
        const int k = sel[i];
        P_[k] = Pn_[k];
        K_[k] = Kn_[k];
        res[k] = r[k];
        active[k] = !(r[k] <= s_.gain_tolerance);
      }
    }
    const bool flagged = failed || active[0] || active[1];
    double worst = res[0];  // numpy's res.max(): NaN propagates
    if (g_ > 1 && !std::isnan(worst) && (std::isnan(res[1]) || res[1] > worst)) worst = res[1];
    gain_residual_ = worst;
    gain_flagged_ = flagged;
    flagged_updates_ += flagged ? 1 : 0;
    for (int k = 0; k < g_; ++k) closed_loop(k);
    return {exact || restart, iterations, worst, flagged};
  }

  void check_table(const Schedule& t) const {
    const auto rows = static_cast<std::size_t>(t.n_samples);
    const auto nx = static_cast<std::size_t>(nx_), n = static_cast<std::size_t>(n_), g = static_cast<std::size_t>(g_);
    const bool keep_P = s_.robust_surface_riccati;
    if (!ref_ || t.n_samples != ref_->n_samples || t.n != n_ || t.g != g_ || t.has_P != keep_P ||
        t.A.size() != rows * nx * nx || t.B.size() != rows * nx * n || t.K.size() != rows * g * n * nx ||
        t.P.size() != (keep_P ? rows * nx * nx : 0) || t.residual.size() != rows || t.flagged.size() != rows)
      throw SettingsFormatError("linearization: the table does not fit this controller and reference");
    for (const std::vector<double>* v : {&t.A, &t.B, &t.K, &t.P})
      for (double x : *v)
        if (!std::isfinite(x)) throw SettingsFormatError("linearization: the table has a non-finite entry");
  }

  // base.py _read_row: row k into A, B, K (and P_LQ when kept), Phi_i = A - B K_i (the update's own
  // expression: closed_loop), the row's residual and flag.  Copies only, no allocation.
  GainReport read_row(long k) {
    using RX = Eigen::Matrix<double, D::NX, D::NX, Eigen::RowMajor>;
    using RXU = Eigen::Matrix<double, D::NX, N, (N == 1 ? Eigen::ColMajor : Eigen::RowMajor)>;
    using RUX = Eigen::Matrix<double, N, D::NX, Eigen::RowMajor>;
    const Schedule& t = *table_;
    const long nx2 = static_cast<long>(nx_) * nx_, nxu = static_cast<long>(nx_) * n_;
    A_ = Eigen::Map<const RX>(t.A.data() + k * nx2, nx_, nx_);
    B_ = Eigen::Map<const RXU>(t.B.data() + k * nxu, nx_, n_);
    for (int i = 0; i < g_; ++i) {
      K_[i] = Eigen::Map<const RUX>(t.K.data() + (k * g_ + i) * nxu, n_, nx_);
      closed_loop(i);
    }
    if (t.has_P) P_[0] = Eigen::Map<const RX>(t.P.data() + k * nx2, nx_, nx_);
    if (k + 1 < t.n_samples) {  // the next step's row, while the plant steps (the table is far larger than the caches)
      prefetch(t.A.data() + (k + 1) * nx2, nx2);
      prefetch(t.B.data() + (k + 1) * nxu, nxu);
      prefetch(t.K.data() + (k + 1) * g_ * nxu, g_ * nxu);
      if (t.has_P) prefetch(t.P.data() + (k + 1) * nx2, nx2);
    }
    gain_residual_ = t.residual[k];
    gain_flagged_ = t.flagged[k] != 0;
    flagged_updates_ += gain_flagged_ ? 1 : 0;
    return {false, 0, gain_residual_, gain_flagged_};
  }

  // controllers.py Controller.step, steps 1-8 after the reference sample.
  void run(const double* q, const double* qd, const double* q_n, const double* v_n, const double* tau_n,
           const double* tau_future, int tau_stride, StepResult& out) {
    const int n = n_;
    // x~ = x - x_N ; xi = -x~ (step 2)
    for (int i = 0; i < n; ++i) {
      x_[i] = q[i] - q_n[i];
      x_[n + i] = qd[i] - v_n[i];
    }
    // base.py _update_gains: every relinearize_every steps; otherwise the held gains' report.
    // linearization = "reference": row k of the table (base.py _read_row), every step.
    GainReport gains{false, 0, gain_residual_, gain_flagged_};
    if (table_) gains = read_row(k_);
    else if (steps_ % s_.relinearize_every == 0) gains = update_model(q, qd, tau_n);

    // Predictions Phi^j x~ for both gains, j = 0..n_c (eqs. 9-10), and u_j = K Phi^j x~.
    // Without the LP only j = 0 is used (numpy computes the rest and drops it).
    const int Jp = interpolate_ ? J_ : 1;
    for (int k = 0; k < g_; ++k) {
      std::vector<VX>& X = X_[k];
      X[0] = x_;
      for (int j = 0; j + 1 < Jp; ++j) X[j + 1].noalias() = prod(Phi_[k], X[j]);
      double* u = k == 0 ? u_lq_.data() : u_ml_.data();
      for (int j = 0; j < Jp; ++j) Eigen::Map<VU>(u + j * n, n).noalias() = prod(K_[k], X[j]);
    }

    // Robust term first (eq. 12; rho update (13)-(16)): it depends on xi and on the previous
    // step only, not on alpha.  robust.py: rho_gradient, rho_update, surface, robust_torque.
    out.tau_robust.assign(static_cast<std::size_t>(n), 0.0);
    if (use_robust_) {
      const VX xi = -x_;
      double rho = rho_;
      if (have_previous_) {
        // dJ_k/drho_{k-1} = xi_k^T Q_ad dxi_k/drho + tau~_{k-1}^T R_ad s_{k-1}   (14)-(15)
        const double grad = xi.dot(qad_.cwiseProduct(dxi_drho_prev_)) + tau_fb_prev_.dot(rad_.cwiseProduct(dtau_drho_prev_));
        rho = std::max(0.0, rho - s_.gamma * grad);  // (13), projected on rho >= 0
      }
      // z = D^T Q xi ("paper": diag(Q) = robust_weight; "riccati": Spong's D^T P_LQ xi)
      VU z(n);
      if (s_.robust_surface_riccati) z.noalias() = prod(P_[0].bottomRows(n), xi);
      else z = rw_.tail(n).cwiseProduct(xi.tail(n));
      const VU sens = z / std::max(z.norm(), s_.epsilon);  // s = dtau_r/drho
      const VU tau_r = rho * sens;                          // tau~_r = rho s   (12)
      VX Bs(nx_);
      Bs.noalias() = prod(B_, sens);
      if (s_.rho_per_second) Bs /= s_.sample_time;          // dxi/drho = -B_c s (printed (15))
      dxi_drho_prev_ = -Bs;
      dtau_drho_prev_ = sens;
      rho_ = rho;
      Eigen::Map<VU>(out.tau_robust.data(), n) = tau_r;
    }
    const Eigen::Map<const VU> tau_r(out.tau_robust.data(), n);

    // alpha from the LP (11) in closed form (interpolation.py constraint_rows, solve_alpha).
    VU tau_s(n);
    const Eigen::Map<const VU> u0_lq(u_lq_.data(), n);
    if (interpolate_) {
      // The LP bounds the applied torque: with robust_in_constraints the (held) robust torque is
      // part of the predicted torque at every j.
      const double* tau_pred = tau_future;
      if (use_robust_ && s_.robust_in_constraints) {
        const int rows = tau_stride ? J_ : 1;
        for (int j = 0; j < rows; ++j)
          for (int i = 0; i < n; ++i) tau_pred_[j * n + i] = tau_future[j * tau_stride + i] + tau_r[i];
        tau_pred = tau_pred_.data();
      }
      for (int j = 1; j < J_; ++j)
        for (int i = 0; i < n; ++i) {
          q_lq_[(j - 1) * n + i] = X_[0][j][i];
          q_ml_[(j - 1) * n + i] = X_[1][j][i];
        }
      constraint_rows(J_, n, tau_pred, tau_stride, u_lq_.data(), u_ml_.data(), q_lq_.data(), q_ml_.data(),
                      tau_max_.data(), dq_max_.data(), d_, e_);
      const AlphaResult a = solve_alpha(d_, e_, scales_);
      out.alpha = a.alpha;
      out.feasible = a.feasible;
      out.violation = a.violation;
      const Eigen::Map<const VU> u0_ml(u_ml_.data(), n);
      tau_s = -((1.0 - a.alpha) * u0_lq + a.alpha * u0_ml);  // eq. 8
    } else {
      out.alpha = 0.0;
      out.feasible = true;
      out.violation = std::numeric_limits<double>::quiet_NaN();
      tau_s = -u0_lq;
    }

    // Torque (eq. 6) and what the next rho update needs.
    const VU tau_fb = tau_s + tau_r;
    tau_fb_prev_ = s_.rho_cost_feedback ? tau_fb : VU(tau_r);
    have_previous_ = true;
    alpha_ = out.alpha;
    ++steps_;
    out.tau.resize(static_cast<std::size_t>(n));
    out.tau_feedback.resize(static_cast<std::size_t>(n));
    out.tau_nominal.assign(tau_n, tau_n + n);
    for (int i = 0; i < n; ++i) {
      out.tau[i] = tau_n[i] + tau_fb[i];
      out.tau_feedback[i] = tau_s[i];
    }
    out.rho = rho_;
    out.exact_gains = gains.exact;
    out.gain_iterations = gains.iterations;
    out.gain_residual = gains.residual;
    out.gain_flagged = gains.flagged;
  }

  Kind kind_;
  Settings s_;
  std::shared_ptr<Linearizer> lin_;
  std::shared_ptr<const Reference> ref_;
  std::shared_ptr<const Schedule> table_;
  long k_ = 0;  // the reference sample of this step (step_sample)
  int n_, nx_, g_ = 1, nc_ = 1, J_ = 2;
  bool interpolate_ = false, use_robust_ = false;
  VX qd_[2];  // diag(Q_k)
  VU rd_[2];  // diag(R_k)
  std::vector<double> tau_max_, dq_max_, scales_;
  VX rw_, qad_;
  VU rad_;
  // State (controllers.py ControllerState).
  long steps_ = 0;
  double rho_ = 0.0, alpha_ = 0.0;
  bool have_previous_ = false;
  VU tau_fb_prev_, dtau_drho_prev_;
  VX dxi_drho_prev_;
  MX P_[2];
  MUX K_[2];
  MX A_;
  MXU B_;
  long exact_solves_ = 0, doublings_ = 0;
  double gain_residual_ = 0.0;
  bool gain_flagged_ = false;
  long flagged_updates_ = 0;
  // Derived and workspaces.
  MX Phi_[2], Phi0_[2], Pn_[2], P0_[2], Sd_[2], F_[2], T_[2], W1_, W2_;
  MUX Kn_[2], K0_[2], BtPA_[2], BtP_, RK_, Kw_;
  MU G_;
  VX x_;
  std::vector<VX> X_[2];
  std::vector<double> u_lq_, u_ml_, q_lq_, q_ml_, tau_pred_, tau_window_, d_, e_;
  std::vector<double> q_ref_, v_ref_, tau_ref_;
};


}  // namespace impl
}  // namespace riapc

#include "schedule_impl.hpp"

namespace riapc {
namespace impl {

template <int N>
std::unique_ptr<Controller> make(Kind kind, std::shared_ptr<Linearizer> lin, const Settings& s,
                                 std::shared_ptr<const Reference> ref, std::shared_ptr<const Schedule> table,
                                 int threads) {
  if (s.linearization_reference && !table) {
    if (!ref)
      throw SettingsFormatError("linearization: 'reference' linearises along the built-in reference; a controller "
                                "without one (external reference samples) needs linearization = 'state'");
    table = compute_schedule<N>(kind, *lin, s, *ref, threads);
  }
  if (!s.linearization_reference) table = nullptr;
  return std::make_unique<ControllerImpl<N>>(kind, std::move(lin), s, std::move(ref), std::move(table));
}

}  // namespace impl
}  // namespace riapc
