// Reader of the plain settings text (see include/riapc/settings.hpp).
#include <cmath>
#include <iterator>
#include <map>

#include "riapc/settings.hpp"
#include "riapc/text_reader.hpp"

namespace riapc {

Kind parse_kind(const std::string& name) {
  if (name == "lq") return Kind::lq;
  if (name == "lq_robust") return Kind::lq_robust;
  if (name == "iapc") return Kind::iapc;
  if (name == "riapc") return Kind::riapc;
  throw SettingsFormatError("controller: unknown name '" + clip_text(name) + "'; expected lq, lq_robust, iapc or riapc");
}

namespace {

[[noreturn]] void fail(const std::string& field, const std::string& msg) {
  throw SettingsFormatError(field + ": " + msg);
}


}  // namespace

void Settings::validate() const {
  const std::size_t n = tau_max.size();
  if (n == 0) fail("tau_max", "no joints");
  auto size = [&](const std::vector<double>& v, std::size_t want, const char* name) {
    if (v.size() != want)
      fail(name, "expected " + std::to_string(want) + " values, got " + std::to_string(v.size()));
  };
  size(input_weight, n, "input_weight");
  size(dq_max, n, "dq_max");
  size(adapt_input_weight, n, "adapt_input_weight");
  size(state_weight, 2 * n, "state_weight");
  size(robust_weight, 2 * n, "robust_weight");
  size(adapt_state_weight, 2 * n, "adapt_state_weight");
  auto positive = [](double x) { return std::isfinite(x) && x > 0; };
  for (double x : tau_max) if (!positive(x)) fail("tau_max", "every entry must be > 0");
  for (double x : dq_max) if (!positive(x)) fail("dq_max", "every entry must be > 0");
  for (double x : input_weight) if (!positive(x)) fail("input_weight", "every entry must be > 0");
  for (double x : adapt_input_weight) if (!positive(x)) fail("adapt_input_weight", "every entry must be > 0");
  if (!positive(sample_time)) fail("sample_time", "must be > 0");
  if (!positive(ml_state_factor)) fail("ml_state_factor", "must be > 0");
  if (!positive(ml_input_factor)) fail("ml_input_factor", "must be > 0");
  if (!positive(epsilon)) fail("epsilon", "must be > 0");
  if (!positive(gain_tolerance)) fail("gain_tolerance", "must be > 0");
  if (!(gamma >= 0) || !std::isfinite(gamma)) fail("gamma", "must be >= 0");
  if (!(rho_start >= 0) || !std::isfinite(rho_start)) fail("rho_start", "must be >= 0");
  if (horizon < 1 || horizon > 10000) fail("horizon", "must be in [1, 10000]");
  if (relinearize_every < 1) fail("relinearize_every", "must be >= 1");
  if (newton_max_iter < 1 || newton_max_iter > 100) fail("newton_max_iterations", "must be in [1, 100]");
}

Settings read_settings(std::istream& in) {
  return read_settings_text(std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()));
}

Settings read_settings_text(const std::string& text) {
  Settings s;
  std::map<std::string, std::vector<double>*> vectors = {
      {"state_weight", &s.state_weight},
      {"input_weight", &s.input_weight},
      {"tau_max", &s.tau_max},
      {"dq_max", &s.dq_max},
      {"robust_weight", &s.robust_weight},
      {"adapt_state_weight", &s.adapt_state_weight},
      {"adapt_input_weight", &s.adapt_input_weight},
  };
  std::map<std::string, double*> scalars = {
      {"sample_time", &s.sample_time}, {"ml_state_factor", &s.ml_state_factor},
      {"ml_input_factor", &s.ml_input_factor}, {"epsilon", &s.epsilon},
      {"gamma", &s.gamma}, {"rho_start", &s.rho_start},
      {"gain_tolerance", &s.gain_tolerance},
  };
  std::map<std::string, int*> integers = {
      {"horizon", &s.horizon}, {"relinearize_every", &s.relinearize_every},
      {"newton_max_iterations", &s.newton_max_iter},
  };
  std::map<std::string, bool*> flags = {{"robust_in_constraints", &s.robust_in_constraints},
                                        {"lookahead", &s.lookahead}};
  TextReader<SettingsFormatError> r(text, "settings");
  bool ended = false;
  while (r.next()) {
    const std::string key = r.key();
    r.skip_key();
    if (key == "end") {
      r.done();
      ended = true;
      break;
    }
    auto bad = [&](const std::string& msg) { r.fail(clip_text(key, 80) + ": " + msg); };
    if (auto it = vectors.find(key); it != vectors.end()) {
      it->second->clear();
      while (r.left() > 0) it->second->push_back(r.number(key));
    } else if (auto it = scalars.find(key); it != scalars.end()) {
      if (r.left() != 1) bad("expected one number");
      *it->second = r.number(key);
    } else if (auto it = integers.find(key); it != integers.end()) {
      if (r.left() != 1) bad("expected one integer");
      // Python writes an int ("5"); a float with an integral value ("5.0") is accepted too.
      const std::string w = r.words()[1];
      double v = 0.0;
      if (!TextReader<SettingsFormatError>::parse_double(w, v) || !std::isfinite(v) || v != std::floor(v) || std::abs(v) > 1e9)
        bad("'" + clip_text(w, 80) + "' is not an integer");
      r.word(key.c_str());
      *it->second = static_cast<int>(v);
    } else if (auto it = flags.find(key); it != flags.end()) {
      if (r.left() != 1 || (r.words()[1] != "true" && r.words()[1] != "false")) bad("expected true or false");
      *it->second = r.word(key.c_str()) == "true";
    } else {
      if (r.left() != 1) bad("expected one word");
      const std::string w = r.word(key.c_str());
      auto pick = [&](const char* a, const char* b) {
        if (w == a) return false;
        if (w == b) return true;
        bad("expected '" + std::string(a) + "' or '" + b + "', got '" + clip_text(w) + "'");
        return false;
      };
      if (key == "robust_surface") s.robust_surface_riccati = pick("paper", "riccati");
      else if (key == "rho_sensitivity") s.rho_per_second = !pick("per_second", "discrete");
      else if (key == "rho_cost_torque") s.rho_cost_feedback = !pick("feedback", "robust");
      else if (key == "discretization") s.discretization = pick("euler", "zoh") ? Discretization::zoh : Discretization::euler;
      else if (key == "linearization") s.linearization_reference = pick("state", "reference");
      else if (key == "qp_solver") { /* the QP-MPC baseline's: not used by this core */ }
      else if (key == "interpolation") {
        // The LP of this core is the paper's LM interpolation; lt, lmt and lmt_qp are the numpy core's.
        if (w != "lm") bad("the native core implements 'lm' only, got '" + clip_text(w) + "'; use the numpy core");
      }
      else bad("unknown setting");
    }
    r.done();
  }
  if (!ended) throw SettingsFormatError("settings: no 'end' line (truncated file?)");
  s.validate();
  return s;
}


}  // namespace riapc
