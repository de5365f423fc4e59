// The plant's floor (docs/native_fmu.md, "Where a C-hosted step goes"): Pinocchio's ABA as the native plant
// FMU calls it (pinocchio::aba, LOCAL convention, the instantiation in libpinocchio_default.so), on the FMU's
// arm (resources/model.txt, read by riapc::read_model_text), 20,000 random states (q in +-3 rad, v in +-2
// rad/s, tau in +-50 N m).  Prints the median and p99 of one call and of four calls back to back (one RK4
// step of Plant::step makes four) [us].  Built with plant.cpp's flags, from a checkout built with pip:
//
//   P=$(python -c 'import cmeel, os; print(os.path.join(os.path.dirname(os.path.dirname(cmeel.__file__)), "cmeel.prefix"))')
//   g++ -std=c++17 -O2 -DNDEBUG -march=x86-64-v2 -ffp-contract=off -DEIGEN_MALLOC_ALREADY_ALIGNED=1 \
//       -DEIGEN_MAX_ALIGN_BYTES=16 -DEIGEN_MAX_STATIC_ALIGN_BYTES=16 -DPINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION \
//       -DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS -DBOOST_MPL_LIMIT_LIST_SIZE=30 -DBOOST_MPL_LIMIT_VECTOR_SIZE=30 \
//       -Inative/include -isystem $P/include -isystem $P/include/eigen3 docs/repro/aba_floor.cpp \
//       build/<dir>/native/fmu/libriapc_fmu_core.a -L$P/lib -lpinocchio_default -Wl,-rpath,$P/lib -o aba_floor
//   ./aba_floor PLANT_DIR/resources/model.txt
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/multibody.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <random>
#include <sstream>
#include <vector>

#include "riapc/model_io.hpp"

namespace {

using Vec = Eigen::VectorXd;
using Ref = Eigen::Ref<const Vec>;

double us_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: %s MODEL_TXT\n", argv[0]);
    return 1;
  }
  std::ifstream file(argv[1]);
  std::stringstream text;
  text << file.rdbuf();
  const pinocchio::Model model = riapc::read_model_text(text.str());
  pinocchio::Data data(model);
  const int N = 20000, n = model.nv;
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::vector<Vec> q(N, Vec(n)), v(N, Vec(n)), tau(N, Vec(n));
  for (int k = 0; k < N; ++k)
    for (int i = 0; i < n; ++i) {
      q[k][i] = 3.0 * u(rng);
      v[k][i] = 2.0 * u(rng);
      tau[k][i] = 50.0 * u(rng);
    }
  std::vector<double> one(N), four(N / 4);
  double sink = 0.0;  // keeps the results alive
  for (int rep = 0; rep < 2; ++rep) {  // the second pass is the one kept (warm caches)
    for (int k = 0; k < N; ++k) {
      const auto t0 = std::chrono::steady_clock::now();
      sink += pinocchio::aba(model, data, Ref(q[k]), Ref(v[k]), Ref(tau[k]), pinocchio::Convention::LOCAL)[0];
      one[k] = us_since(t0);
    }
    for (int k = 0; k < N / 4; ++k) {
      const auto t0 = std::chrono::steady_clock::now();
      for (int j = 4 * k; j < 4 * k + 4; ++j)
        sink += pinocchio::aba(model, data, Ref(q[j]), Ref(v[j]), Ref(tau[j]), pinocchio::Convention::LOCAL)[0];
      four[k] = us_since(t0);
    }
  }
  std::sort(one.begin(), one.end());
  std::sort(four.begin(), four.end());
  std::printf("n %d aba_median_us %.2f aba_p99_us %.2f four_aba_median_us %.2f four_aba_p99_us %.2f (checksum %.6g)\n", n,
              one[N / 2], one[N * 99 / 100], four[N / 8], four[N / 4 * 99 / 100], sink);
  return 0;
}
