// The FMI 3.0 layer's shared parts (fmi3_support.hpp): value references -> the Slave's scalars,
// the state masks' message, the logger adapter, fmi3DoStep's out-arguments.
#include "fmi3_support.hpp"

#include <cstring>
#include <limits>

namespace riapc_fmu {
namespace fmi3 {

const char* kind_name(Kind k) {
  switch (k) {
    case Kind::Float32: return "Float32";
    case Kind::Float64: return "Float64";
    case Kind::Int8: return "Int8";
    case Kind::UInt8: return "UInt8";
    case Kind::Int16: return "Int16";
    case Kind::UInt16: return "UInt16";
    case Kind::Int32: return "Int32";
    case Kind::UInt32: return "UInt32";
    case Kind::Int64: return "Enumeration";
    case Kind::UInt64: return "UInt64";
    case Kind::Boolean: return "Boolean";
    case Kind::String: return "String";
    case Kind::Binary: return "Binary";
    case Kind::Clock: return "Clock";
  }
  return "?";
}

namespace {

/// "an Int32", "a Float64": the type with its article (Int64 is what fmi3GetInt64 asks for).
std::string a_kind(Kind k, bool asked) {
  const std::string name = asked && k == Kind::Int64 ? "Int64" : kind_name(k);
  const bool vowel = name[0] == 'I' || name[0] == 'U' || name[0] == 'E';
  return (vowel ? "an " : "a ") + name;
}

/// The get function of a kind ("fmi3GetInt64"), for the hint of a type refusal.
std::string getter(Kind k, bool set) {
  const char* t = k == Kind::Int64 ? "Int64" : kind_name(k);
  return std::string(set ? "fmi3Set" : "fmi3Get") + t;
}

/// An FMI 3.0 variable of this instance: its type, name, number of values, scalars.
struct Var3 {
  Kind kind = Kind::Float64;
  std::string name;
  std::size_t count = 1;
  const std::vector<fmi2ValueReference>* ks = nullptr;  // nullptr for time and n_joints
  bool is_time = false, is_n = false;
};

Kind kind_of(const ScalarVar& v) {
  switch (v.type) {
    case Type::Real: return Kind::Float64;
    case Type::Integer: return v.items.empty() ? Kind::Int32 : Kind::Int64;
    case Type::Boolean: return Kind::Boolean;
    case Type::String: return Kind::String;
  }
  return Kind::Float64;
}

bool describe(const Instance& in, fmi3ValueReference vr, Var3& out) {
  const VariableMap& m = in.slave->variables();
  if (vr == m.time_vr) {
    out = Var3{Kind::Float64, "time", 1, nullptr, true, false};
    return true;
  }
  if (vr == m.n_joints_vr) {
    out = Var3{Kind::UInt64, "n_joints", 1, nullptr, false, true};
    return true;
  }
  auto it = m.by_vr3.find(vr);
  if (it == m.by_vr3.end()) return false;
  const ScalarVar& first = m.vars[static_cast<std::size_t>(it->second.front())];
  out = Var3{kind_of(first), first.element >= 0 ? first.base : first.name, it->second.size(), &in.scalars.at(vr), false, false};
  return true;
}

/// Check one get/set call (every value reference of type `want`, nValues their total, the state
/// allows setting each) and collect its scalars into in.ks (time and n_joints have none).
fmi3Status check(Instance& in, const char* call, Kind want, const fmi3ValueReference vr[], size_t nvr, const void* values,
                 size_t nValues, bool set) {
  Slave& s = *in.slave;
  const std::string fn = call;
  in.ks.clear();
  if (nvr == 0) {
    if (nValues != 0) return status3(s.fail(fmi2Error, fn + ": nValues = " + std::to_string(nValues) + " for no value references"));
    return fmi3OK;
  }
  if (vr == nullptr) return status3(s.fail(fmi2Error, fn + ": valueReferences is NULL (nValueReferences = " + std::to_string(nvr) + ")"));
  std::size_t total = 0;
  const bool configuring = s.mode() == Mode::configuration;
  for (size_t k = 0; k < nvr; ++k) {
    Var3 v;
    const std::string ref = "value reference " + std::to_string(vr[k]);
    if (!describe(in, vr[k], v)) return status3(s.fail(fmi2Error, fn + ": " + ref + " is not a variable of " + s.variables().model));
    if (v.kind != want)
      return status3(s.fail(fmi2Error, fn + ": " + ref + " (" + v.name + ") is " + a_kind(v.kind, false) + ", not " + a_kind(want, true) +
                                           " (" + getter(v.kind, set) + " " + (set ? "sets" : "reads") + " it)"));
    if (set && v.is_time)
      return status3(s.fail(fmi2Error, fn + ": time (" + ref + ") is the independent variable: it cannot be set (fmi3DoStep advances it); "
                                           "nothing was changed"));
    if (set && configuring && !v.is_n)
      return status3(s.fail(fmi2Error, fn + ": in Configuration Mode only the structural parameter n_joints can be set, not " + v.name +
                                           " (" + ref + "); nothing was changed"));
    if (set && v.is_n && !configuring)
      return status3(s.fail(fmi2Error, fn + ": n_joints (" + ref + ") is a structural parameter: it can be set only in Configuration Mode "
                                           "(fmi3EnterConfigurationMode, from Instantiated); nothing was changed"));
    total += v.count;
    if (v.ks != nullptr) in.ks.insert(in.ks.end(), v.ks->begin(), v.ks->end());
  }
  if (total != nValues)
    return status3(s.fail(fmi2Error, fn + ": nValues = " + std::to_string(nValues) + ", but the " + std::to_string(nvr) +
                                         " value reference" + (nvr == 1 ? " has " : "s have ") + std::to_string(total) + " value" +
                                         (total == 1 ? "" : "s") + (set ? "; nothing was changed" : "")));
  if (values == nullptr) return status3(s.fail(fmi2Error, fn + ": values is NULL (nValues = " + std::to_string(nValues) + ")"));
  return fmi3OK;
}

std::string escaped(const char* text, bool from_format) {
  std::string out;
  for (const char* p = text; *p != '\0'; ++p) {
    if (from_format && p[0] == '%' && p[1] == '%') {
      out.push_back('%');
      ++p;
    } else if (*p == '#') {
      out += "##";  // FMI 3.0: '#' escapes itself (#<vr># names a variable)
    } else {
      out.push_back(*p);
    }
  }
  return out;
}

}  // namespace

void Instance::build_scalars() {
  const VariableMap& m = slave->variables();
  for (const auto& kv : m.by_vr3) {
    std::vector<fmi2ValueReference>& ks = scalars[kv.first];
    for (int idx : kv.second) ks.push_back(m.vars[static_cast<std::size_t>(idx)].vr);
  }
}

void adapter(fmi2ComponentEnvironment env, fmi2String, fmi2Status status, fmi2String category, fmi2String message, ...) {
  auto* in = static_cast<Instance*>(env);
  if (in == nullptr || in->log_message == nullptr || message == nullptr) return;
  // The Slave's text is a printf format with every % doubled (Slave::log); FMI 3.0 takes plain text.
  const std::string text = escaped(message, true);
  in->log_message(in->environment, status3(status), category, text.c_str());
}

void log_to(fmi3LogMessageCallback log, fmi3InstanceEnvironment env, const char* instance, fmi3Status status, const std::string& msg) {
  if (log == nullptr) return;
  const std::string text = escaped((clip(instance ? instance : "?") + ": " + msg).c_str(), false);
  log(env, status, status == fmi3OK ? "logAll" : "logStatusError", text.c_str());
}

fmi3Status allowed(const Slave& s, const char* call, unsigned mask, unsigned shown, const char* why) {
  const Mode mode = s.mode();
  if (mask & static_cast<unsigned>(mode)) return fmi3OK;
  if (shown == 0) shown = mask;
  std::string msg = std::string(call) + ": not allowed in " + mode_name3(mode);
  if (why != nullptr && (shown & static_cast<unsigned>(mode))) {
    msg += std::string(": ") + why + "; nothing was changed";  // FMI 3.0 allows it here, this FMU does not offer it
  } else {
    std::string states;
    for (Mode m : {Mode::instantiated, Mode::configuration, Mode::initialization, Mode::stepping, Mode::terminated})
      if (shown & static_cast<unsigned>(m)) states += (states.empty() ? "" : ", ") + std::string(mode_name3(m));
    msg += " (FMI 3.0 allows it in: " + (states.empty() ? std::string("none") : states) + (why ? std::string("; ") + why : "") +
           "); nothing was changed";
  }
  if (mode == Mode::initialization && !s.init_error().empty() && std::strcmp(call, "fmi3DoStep") == 0)
    msg += " (not initialised: " + s.init_error() + ")";
  return status3(s.fail(fmi2Error, msg));
}

// ------------------------------------------------------------------ get / set
fmi3Status get_float64(Instance& in, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[], size_t nValues) {
  const char* call = "fmi3GetFloat64";
  fmi3Status st = check(in, call, Kind::Float64, vr, nvr, values, nValues, false);
  if (st != fmi3OK || nvr == 0) return st;
  Slave& s = *in.slave;
  std::size_t pos = 0;
  for (size_t k = 0; k < nvr; ++k) {
    if (vr[k] == s.variables().time_vr) {
      values[pos++] = s.time();
      continue;
    }
    const std::vector<fmi2ValueReference>& ks = in.scalars.at(vr[k]);
    const fmi2Status g = s.get_real(ks.data(), ks.size(), values + pos, call);
    if (g != fmi2OK) return status3(g);
    pos += ks.size();
  }
  return fmi3OK;
}

fmi3Status set_float64(Instance& in, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 values[], size_t nValues) {
  const char* call = "fmi3SetFloat64";
  fmi3Status st = check(in, call, Kind::Float64, vr, nvr, values, nValues, true);
  if (st != fmi3OK || nvr == 0) return st;
  return status3(in.slave->set_real(in.ks.data(), in.ks.size(), values, call));  // all or nothing
}

static_assert(sizeof(fmi3Int32) == sizeof(fmi2Integer), "fmi3Int32 and fmi2Integer differ");

fmi3Status get_int32(Instance& in, const fmi3ValueReference vr[], size_t nvr, fmi3Int32 values[], size_t nValues) {
  const char* call = "fmi3GetInt32";
  fmi3Status st = check(in, call, Kind::Int32, vr, nvr, values, nValues, false);
  if (st != fmi3OK || nvr == 0) return st;
  return status3(in.slave->get_integer(in.ks.data(), in.ks.size(), reinterpret_cast<fmi2Integer*>(values), call));
}

fmi3Status set_int32(Instance& in, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 values[], size_t nValues) {
  const char* call = "fmi3SetInt32";
  fmi3Status st = check(in, call, Kind::Int32, vr, nvr, values, nValues, true);
  if (st != fmi3OK || nvr == 0) return st;
  return status3(in.slave->set_integer(in.ks.data(), in.ks.size(), reinterpret_cast<const fmi2Integer*>(values), call));
}

fmi3Status get_int64(Instance& in, const fmi3ValueReference vr[], size_t nvr, fmi3Int64 values[], size_t nValues) {
  const char* call = "fmi3GetInt64";
  fmi3Status st = check(in, call, Kind::Int64, vr, nvr, values, nValues, false);
  if (st != fmi3OK || nvr == 0) return st;
  in.ints.resize(in.ks.size());
  const fmi2Status g = in.slave->get_integer(in.ks.data(), in.ks.size(), in.ints.data(), call);
  if (g != fmi2OK) return status3(g);
  for (std::size_t k = 0; k < in.ints.size(); ++k) values[k] = in.ints[k];
  return fmi3OK;
}

fmi3Status set_int64(Instance& in, const fmi3ValueReference vr[], size_t nvr, const fmi3Int64 values[], size_t nValues) {
  const char* call = "fmi3SetInt64";
  fmi3Status st = check(in, call, Kind::Int64, vr, nvr, values, nValues, true);
  if (st != fmi3OK || nvr == 0) return st;
  Slave& s = *in.slave;
  in.ints.resize(in.ks.size());
  for (std::size_t k = 0; k < in.ks.size(); ++k) {
    if (values[k] < std::numeric_limits<int>::min() || values[k] > std::numeric_limits<int>::max()) {
      const VariableMap& m = s.variables();
      const ScalarVar& v = m.vars[static_cast<std::size_t>(m.by_vr.at(in.ks[k]))];
      return status3(s.fail(fmi2Error, std::string(call) + ": " + v.name + " = " + std::to_string(values[k]) +
                                           " is not one of the enumeration's items (their values are Int32); nothing was changed"));
    }
    in.ints[k] = static_cast<int>(values[k]);
  }
  return status3(s.set_integer(in.ks.data(), in.ks.size(), in.ints.data(), call));
}

fmi3Status get_uint64(Instance& in, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 values[], size_t nValues) {
  fmi3Status st = check(in, "fmi3GetUInt64", Kind::UInt64, vr, nvr, values, nValues, false);
  if (st != fmi3OK) return st;
  for (size_t k = 0; k < nvr; ++k) values[k] = static_cast<fmi3UInt64>(in.slave->variables().joints);  // n_joints only
  return fmi3OK;
}

fmi3Status set_uint64(Instance& in, const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 values[], size_t nValues) {
  const char* call = "fmi3SetUInt64";
  fmi3Status st = check(in, call, Kind::UInt64, vr, nvr, values, nValues, true);
  if (st != fmi3OK) return st;
  Slave& s = *in.slave;
  const auto n = static_cast<fmi3UInt64>(s.variables().joints);
  for (size_t k = 0; k < nvr; ++k)
    if (values[k] != n)
      return status3(s.fail(fmi2Error, std::string(call) + ": n_joints = " + std::to_string(values[k]) + ", but the arm of this FMU " +
                                           "(resources/model.txt) has " + std::to_string(n) + " joints: n_joints can only be " +
                                           std::to_string(n) + "; nothing was changed"));
  return fmi3OK;  // its value already
}

fmi3Status get_boolean(Instance& in, const fmi3ValueReference vr[], size_t nvr, fmi3Boolean values[], size_t nValues) {
  const char* call = "fmi3GetBoolean";
  fmi3Status st = check(in, call, Kind::Boolean, vr, nvr, values, nValues, false);
  if (st != fmi3OK || nvr == 0) return st;
  in.ints.resize(in.ks.size());
  const fmi2Status g = in.slave->get_boolean(in.ks.data(), in.ks.size(), in.ints.data(), call);
  if (g != fmi2OK) return status3(g);
  for (std::size_t k = 0; k < in.ints.size(); ++k) values[k] = in.ints[k] != fmi2False;
  return fmi3OK;
}

fmi3Status set_boolean(Instance& in, const fmi3ValueReference vr[], size_t nvr, const fmi3Boolean values[], size_t nValues) {
  const char* call = "fmi3SetBoolean";
  fmi3Status st = check(in, call, Kind::Boolean, vr, nvr, values, nValues, true);
  if (st != fmi3OK || nvr == 0) return st;
  in.ints.resize(in.ks.size());
  for (std::size_t k = 0; k < in.ks.size(); ++k) in.ints[k] = values[k] ? fmi2True : fmi2False;
  return status3(in.slave->set_boolean(in.ks.data(), in.ks.size(), in.ints.data(), call));
}

fmi3Status get_string(Instance& in, const fmi3ValueReference vr[], size_t nvr, fmi3String values[], size_t nValues) {
  const char* call = "fmi3GetString";
  fmi3Status st = check(in, call, Kind::String, vr, nvr, values, nValues, false);
  if (st != fmi3OK || nvr == 0) return st;
  return status3(in.slave->get_string(in.ks.data(), in.ks.size(), values, call));
}

fmi3Status set_string(Instance& in, const fmi3ValueReference vr[], size_t nvr, const fmi3String values[], size_t nValues) {
  const char* call = "fmi3SetString";
  fmi3Status st = check(in, call, Kind::String, vr, nvr, values, nValues, true);
  if (st != fmi3OK || nvr == 0) return st;
  return status3(in.slave->set_string(in.ks.data(), in.ks.size(), values, call));
}

fmi3Status no_such_type(Instance& in, Kind want, bool set, const fmi3ValueReference vr[], size_t nvr, size_t nValues) {
  const std::string call = getter(want, set);
  static const char dummy = 0;  // the values are never touched: every value reference is refused first
  return check(in, call.c_str(), want, vr, nvr, &dummy, nValues, set);
}

// ------------------------------------------------------------------ fmi3DoStep
fmi3Status do_step(Instance& in, fmi3Float64 t, fmi3Float64 h, fmi3Boolean no_set_prior, fmi3Boolean* event_handling_needed,
                   fmi3Boolean* terminate_simulation, fmi3Boolean* early_return, fmi3Float64* last_successful_time) {
  Slave& s = *in.slave;
  const char* null = event_handling_needed == nullptr  ? "eventHandlingNeeded"
                     : terminate_simulation == nullptr ? "terminateSimulation"
                     : early_return == nullptr         ? "earlyReturn"
                     : last_successful_time == nullptr ? "lastSuccessfulTime"
                                                       : nullptr;
  if (null != nullptr) return status3(s.fail(fmi2Error, std::string("fmi3DoStep: ") + null + " is NULL; nothing was changed"));
  const fmi2Status st = s.do_step(t, h, no_set_prior ? fmi2True : fmi2False);
  *event_handling_needed = false;  // no Event Mode (hasEventMode = false)
  *terminate_simulation = false;   // a refused step is fmi3Discard with the instance as before: the host may retry
  *early_return = false;           // never (canReturnEarlyAfterIntermediateUpdate = false)
  *last_successful_time = s.time();
  return status3(st);
}

}  // namespace fmi3
}  // namespace riapc_fmu
