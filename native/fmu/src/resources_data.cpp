// Readers of the data files of the native FMUs' resources/ (see resources.hpp): the plant's
// constants (plant.txt) and the controller's built-in reference (reference.txt).
#include <memory>
#include <string>
#include <vector>

#include "resource_lines.hpp"

namespace riapc_fmu {

using detail::Lines;
using riapc::clip_text;

// ------------------------------------------------------------------ plant.txt
PlantConstants read_plant_constants(const std::string& path, int n) {
  Lines r(path);
  PlantConstants c;
  r.expect("riapc-plant");
  r.integer("format version", 1, 1);
  r.done();
  auto vec = [&](std::vector<double>& out, const char* what) {
    out.clear();
    while (r.left() > 0) out.push_back(r.number(what));
    if (static_cast<int>(out.size()) != n)
      r.fail(std::string(what) + ": expected " + std::to_string(n) + " values, got " + std::to_string(out.size()));
  };
  bool fv = false, fp = false, fn = false;
  while (true) {
    if (!r.next()) r.fail("unexpected end of file, expected 'end'");
    const std::string key = r.key();
    r.skip_key();
    if (key == "end") break;
    if (key == "coulomb_band") c.coulomb_band = r.number("coulomb_band");
    else if (key == "max_substeps") c.max_substeps = r.integer("max_substeps", 1, 1000000000L);
    else if (key == "max_step") c.max_step = r.number("max_step");
    else if (key == "scale_range") {
      c.scale_min = r.number("scale_range");
      c.scale_max = r.number("scale_range");
    } else if (key == "payload_mass_max") c.payload_mass_max = r.number("payload_mass_max");
    else if (key == "payload_offset_max") c.payload_offset_max = r.number("payload_offset_max");
    else if (key == "payload_frame") c.payload_frame = r.word("payload_frame");
    else if (key == "friction_viscous") { vec(c.viscous, "friction_viscous"); fv = true; }
    else if (key == "friction_coulomb_pos") { vec(c.coulomb_pos, "friction_coulomb_pos"); fp = true; }
    else if (key == "friction_coulomb_neg") { vec(c.coulomb_neg, "friction_coulomb_neg"); fn = true; }
    else r.fail("unknown key '" + clip_text(key, 80) + "'");
    r.done();
  }
  if (!(c.coulomb_band >= 0.0)) r.fail("coulomb_band must be >= 0");
  if ((fv || fp || fn) && !(fv && fp && fn)) r.fail("friction needs friction_viscous, friction_coulomb_pos and friction_coulomb_neg");
  c.has_friction = fv;
  return c;
}

// ------------------------------------------------------------------ reference.txt
ReferenceFile read_reference(const std::string& path) {
  Lines r(path);
  ReferenceFile out;
  auto ref = std::make_shared<riapc::Reference>();
  r.expect("riapc-reference");
  r.integer("format version", 1, 1);
  r.done();
  r.expect("joints");
  ref->n = static_cast<int>(r.integer("joints", 1, 1000));
  r.done();
  r.expect("samples");
  ref->n_samples = static_cast<int>(r.integer("samples", 1, 100000000L));
  r.done();
  // Before allocating: every sample is a line "row" + 4 n numbers, at least 4 + 8 n bytes.
  r.check_count(ref->n_samples, 4 + 8 * static_cast<std::size_t>(ref->n), "samples");
  r.expect("h");
  ref->h = r.number("h");
  if (!(ref->h > 0.0)) r.fail("h must be > 0");
  r.done();
  r.expect("t0");
  ref->t0 = r.number("t0");
  r.done();
  const int n = ref->n;
  const std::size_t count = static_cast<std::size_t>(ref->n_samples) * static_cast<std::size_t>(n);
  ref->q.resize(count);
  ref->qd.resize(count);
  ref->tau.resize(count);
  out.qdd.resize(count);
  for (int k = 0; k < ref->n_samples; ++k) {
    r.expect("row");
    double* dst[4] = {ref->q.data(), ref->qd.data(), out.qdd.data(), ref->tau.data()};
    const char* what[4] = {"q", "qd", "qdd", "tau"};
    for (int a = 0; a < 4; ++a)
      for (int i = 0; i < n; ++i) dst[a][static_cast<std::size_t>(k) * n + i] = r.number(what[a]);
    r.done();
  }
  r.expect("end");
  r.done();
  out.ref = ref;
  return out;
}

}  // namespace riapc_fmu
