// The dynamic-size instantiation: any joint count (workspaces allocated once, at construction).
#include "controller_impl.hpp"

namespace riapc {
namespace impl {
std::unique_ptr<Controller> make_dynamic(Kind kind, std::shared_ptr<Linearizer> lin, const Settings& s,
                                         std::shared_ptr<const Reference> ref, std::shared_ptr<const Schedule> table,
                                         int threads) {
  return make<Eigen::Dynamic>(kind, std::move(lin), s, std::move(ref), std::move(table), threads);
}
}  // namespace impl

void sda_dare_rowmajor(int nx, int nu, const double* A, const double* B, const double* q, const double* r, double* X) {
  using RM = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  const Eigen::MatrixXd Ae = Eigen::Map<const RM>(A, nx, nx), Be = Eigen::Map<const RM>(B, nx, nu);
  const Eigen::VectorXd qe = Eigen::Map<const Eigen::VectorXd>(q, nx), re = Eigen::Map<const Eigen::VectorXd>(r, nu);
  Eigen::MatrixXd Xe(nx, nx);
  sda_dare(Ae, Be, qe, re, Xe);
  Eigen::Map<RM>(X, nx, nx) = Xe;
}
}  // namespace riapc
