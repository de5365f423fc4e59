// Reader of the plain model format (see include/riapc/model_io.hpp).  Every value is copied into
// the pinocchio::Model as written, never recomputed (no appendBodyToJoint: summing an inertia
// onto a zero one is not exact), so that the C++ model equals the Python one to the bit.
#include "riapc/model_io.hpp"
#include "riapc/text_reader.hpp"

#include <cmath>
#include <iterator>
#include <sstream>
#include <vector>

#include <pinocchio/multibody/joint.hpp>
#include <pinocchio/multibody.hpp>

namespace riapc {
namespace {

using Reader = TextReader<ModelFormatError>;

pinocchio::SE3 read_se3(Reader& r) {
  Eigen::Matrix3d R;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) R(i, j) = r.number("rotation");
  Eigen::Vector3d t;
  for (int i = 0; i < 3; ++i) t(i) = r.number("translation");
  return pinocchio::SE3(R, t);
}

pinocchio::Inertia read_inertia(Reader& r) {
  const double mass = r.number("mass");  // finite (TextReader::number)
  if (mass < 0.0) r.fail("mass: " + format_number(mass) + " must be >= 0");
  Eigen::Vector3d c;
  for (int i = 0; i < 3; ++i) c(i) = r.number("com");
  Eigen::Matrix<double, 6, 1> I;  // Pinocchio's Symmetric3 order: xx, xy, yy, xz, yz, zz
  for (int i = 0; i < 6; ++i) I(i) = r.number("rotational inertia");
  return pinocchio::Inertia(mass, c, pinocchio::Symmetric3(I));
}

pinocchio::JointModel make_joint(Reader& r, const std::string& type, const Eigen::Vector3d& axis) {
  using namespace pinocchio;
  if (type == "JointModelRX") return JointModelRX();
  if (type == "JointModelRY") return JointModelRY();
  if (type == "JointModelRZ") return JointModelRZ();
  if (type == "JointModelPX") return JointModelPX();
  if (type == "JointModelPY") return JointModelPY();
  if (type == "JointModelPZ") return JointModelPZ();
  if (type == "JointModelRevoluteUnaligned") return JointModelRevoluteUnaligned(axis);
  if (type == "JointModelPrismaticUnaligned") return JointModelPrismaticUnaligned(axis);
  r.fail("joint type '" + clip_text(type, 80) +
         "' is not supported (revolute or prismatic joints with nq == nv only)");
}

}  // namespace

pinocchio::Model read_model(std::istream& in) {
  return read_model_text(std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()));
}

pinocchio::Model read_model_text(const std::string& text) {
  Reader r(text, "model file");
  r.expect("riapc-model");
  if (r.integer("format version", 1, 1) != 1) r.fail("unknown format version");
  r.done();
  pinocchio::Model model;
  r.expect("name");
  model.name = r.word("name");
  r.done();
  r.expect("gravity");
  for (int i = 0; i < 3; ++i) model.gravity.linear()[i] = r.number("gravity");
  model.gravity.angular().setZero();
  r.done();
  r.expect("joints");
  const long nj = r.integer("joint count", 1, 10000);
  r.done();
  r.check_count(nj, 40, "joints");  // a joint line and an inertia line each
  std::vector<pinocchio::Inertia> inertias;
  for (long j = 1; j <= nj; ++j) {
    r.expect("joint");
    const std::string name = r.word("joint name");
    const std::string type = r.word("joint type");
    const long parent = r.integer("parent joint", 0, j - 1);
    Eigen::Vector3d axis;
    for (int i = 0; i < 3; ++i) axis(i) = r.number("axis");
    const pinocchio::SE3 placement = read_se3(r);
    r.done();
    model.addJoint(static_cast<pinocchio::JointIndex>(parent), make_joint(r, type, axis), placement, name);
    r.expect("inertia");
    inertias.push_back(read_inertia(r));
    r.done();
  }
  for (long j = 1; j <= nj; ++j) model.inertias[static_cast<std::size_t>(j)] = inertias[static_cast<std::size_t>(j - 1)];

  // Vectors, then frames.
  struct Field {
    const char* name;
    Eigen::VectorXd* value;
    int size;
  };
  const Field fields[] = {
      {"armature", &model.armature, model.nv},
      {"rotorInertia", &model.rotorInertia, model.nv},
      {"rotorGearRatio", &model.rotorGearRatio, model.nv},
      {"lowerDryFrictionLimit", &model.lowerDryFrictionLimit, model.nv},
      {"upperDryFrictionLimit", &model.upperDryFrictionLimit, model.nv},
      {"damping", &model.damping, model.nv},
      {"lowerEffortLimit", &model.lowerEffortLimit, model.nv},
      {"upperEffortLimit", &model.upperEffortLimit, model.nv},
      {"lowerVelocityLimit", &model.lowerVelocityLimit, model.nv},
      {"upperVelocityLimit", &model.upperVelocityLimit, model.nv},
      {"lowerPositionLimit", &model.lowerPositionLimit, model.nq},
      {"upperPositionLimit", &model.upperPositionLimit, model.nq},
      {"positionLimitMargin", &model.positionLimitMargin, model.nq},
  };
  while (true) {
    if (!r.next()) r.fail("unexpected end of file, expected 'frames'");
    if (r.key() != "vector") break;
    r.skip_key();
    const std::string name = r.word("vector name");
    const Field* f = nullptr;
    for (const Field& cand : fields)
      if (name == cand.name) f = &cand;
    if (f == nullptr) r.fail("unknown vector '" + clip_text(name, 80) + "'");
    Eigen::VectorXd v(f->size);
    // Limits may be +-inf (no limit); every other number of the file must be finite.
    const bool is_limit = name.find("Limit") != std::string::npos && name != "positionLimitMargin";
    for (int i = 0; i < f->size; ++i) v(i) = r.number(f->name, is_limit);
    r.done();
    *f->value = v;
  }
  if (r.key() != "frames") r.fail("expected 'frames', got '" + clip_text(r.key(), 80) + "'");
  r.skip_key();
  const long nf = r.integer("frame count", 0, 100000);
  r.done();
  r.check_count(nf, 40, "frames");
  for (long k = 1; k <= nf; ++k) {
    r.expect("frame");
    const std::string name = r.word("frame name");
    const long pj = r.integer("frame parent joint", 0, nj);
    const long pf = r.integer("frame parent frame", 0, k - 1);
    const long type = r.integer("frame type", 1, 16);
    const pinocchio::SE3 placement = read_se3(r);
    const pinocchio::Inertia inertia = read_inertia(r);
    r.done();
    // append_inertia = false: the joint inertias above already hold every body.
    model.addFrame(pinocchio::Frame(name, static_cast<pinocchio::JointIndex>(pj),
                                    static_cast<pinocchio::FrameIndex>(pf), placement,
                                    static_cast<pinocchio::FrameType>(type), inertia),
                   false);
  }
  r.expect("end");
  r.done();
  return model;
}


}  // namespace riapc
