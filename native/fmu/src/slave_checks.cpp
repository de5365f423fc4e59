// The checks the models call (slave.hpp, "helpers for the models"): parameters against their table
// ranges and choices, inputs and outputs against their scales and bounds, the parameters' key.
#include <cmath>
#include <cstdio>

#include "slave.hpp"

namespace riapc_fmu {
namespace {

/// Python's repr of a parameter value of this variable's type.
std::string value_repr(const ScalarVar& v, const Values& vals) {
  const auto slot = static_cast<std::size_t>(v.slot);
  switch (v.type) {
    case Type::Real: return num(vals.r[slot]);
    case Type::Integer: return std::to_string(vals.i[slot]);
    case Type::Boolean: return vals.b[slot] ? "True" : "False";
    case Type::String: return "'" + clip(vals.s[slot]) + "'";
  }
  return "?";
}

}  // namespace

// ------------------------------------------------------------------ checks for the models
const std::string& Slave::item(const ScalarVar* v) const {
  static const std::string* none = new std::string;
  const int x = v_.i[static_cast<std::size_t>(v->slot)];
  for (const auto& it : v->items)
    if (it.second == x) return it.first;
  return *none;
}

std::string Slave::check_parameters() const {
  for (const ScalarVar& v : vars_->vars) {
    if (v.causality != Causality::parameter) continue;
    const auto slot = static_cast<std::size_t>(v.slot);
    double x = 0.0;
    if (v.type == Type::Real) {
      x = v_.r[slot];
      if (!std::isfinite(x)) return "parameter " + v.name + " = " + num(x) + " must be finite";
    } else if (v.type == Type::Integer) {
      x = v_.i[slot];
    } else if (v.type == Type::Boolean) {
      continue;
    }
    if (!v.choices.empty()) {
      const std::string text = v.type == Type::String ? v_.s[slot] : std::to_string(v_.i[slot]);
      bool ok = false;
      std::string list;
      for (std::size_t c = 0; c < v.choices.size(); ++c) {
        ok = ok || v.choices[c] == text;
        // an enumeration lists its items as riapc.fmi.variables.Var.items_text does: "lq (1), lq_robust (2)"
        list += (list.empty() ? "" : ", ") + (v.items.empty() ? v.choices[c] : v.items[c].first + " (" + v.choices[c] + ")");
      }
      if (!ok) return "parameter " + v.name + " = " + value_repr(v, v_) + ": expected one of " + list;
    }
    if (v.type == Type::String) continue;
    const std::string unit = v.unit.empty() ? "" : " " + v.unit;
    const std::string open = v.low_open ? "(" : "[";
    if (v.has_low && (v.low_open ? x <= v.low : x < v.low)) {
      const std::string rng = v.has_high ? open + riapc::format_g(v.low) + ", " + riapc::format_g(v.high) + "]"
                                         : std::string(v.low_open ? ">" : ">=") + " " + riapc::format_g(v.low);
      return "parameter " + v.name + " = " + value_repr(v, v_) + " must be " + (v.has_high ? "in " : "") + rng + unit;
    }
    if (v.has_high && x > v.high) {
      const std::string rng = v.has_low ? open + riapc::format_g(v.low) + ", " + riapc::format_g(v.high) + "]" : "<= " + riapc::format_g(v.high);
      return "parameter " + v.name + " = " + value_repr(v, v_) + " must be " + (v.has_low ? "in " : "") + rng + unit;
    }
  }
  return "";
}

std::string Slave::check_inputs(std::initializer_list<const std::vector<const ScalarVar*>*> inputs, double t) const {
  for (const std::vector<const ScalarVar*>* list : inputs) {
    for (const ScalarVar* v : *list) {
      const double x = v_.r[static_cast<std::size_t>(v->slot)];
      if (!std::isfinite(x))
        return "input " + v->name + " = " + num(x) + " at t = " + num(t) + " is not finite; step discarded";
      if (v->has_high && std::abs(x) > v->high)
        return "input " + v->name + " = " + num(x) + " at t = " + num(t) + " exceeds +-" + riapc::format_g(v->high) + " " +
               v->unit + "; step discarded";
    }
  }
  return "";
}

std::string Slave::check_outputs(double t) const {
  for (const ScalarVar* v : real_outputs_) {
    const double x = v_.r[static_cast<std::size_t>(v->slot)];
    if (!std::isfinite(x)) return "output " + v->name + " = " + num(x) + " at t = " + num(t) + " is not finite; step discarded";
    if (v->has_high && std::abs(x) > v->high)
      return "output " + v->name + " = " + num(x) + " at t = " + num(t) + " exceeds its bound +-" + riapc::format_g(v->high) +
             (v->unit.empty() ? "" : " " + v->unit) + "; step discarded";
  }
  return "";
}

std::string Slave::parameter_key() const {
  Writer w;
  for (const ScalarVar& v : vars_->vars) {
    if (v.causality != Causality::parameter) continue;
    const auto slot = static_cast<std::size_t>(v.slot);
    switch (v.type) {
      case Type::Real: w.f64(v_.r[slot]); break;
      case Type::Integer: w.i64(v_.i[slot]); break;
      case Type::Boolean: w.i64(v_.b[slot]); break;
      case Type::String: w.str(v_.s[slot]); break;
    }
  }
  return std::string(w.bytes.begin(), w.bytes.end());
}

}  // namespace riapc_fmu
