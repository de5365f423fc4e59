// The FMI 3.0 layer over the Slave (fmi3_api.cpp exports the functions; this is what they share):
// an instance (the Slave + the host's callbacks + scratch buffers), the state masks, the
// translation of FMI 3.0 value references (arrays, `time`, `n_joints`) to the Slave's scalars.
// Nothing here dereferences an instance before fmi3_api.cpp has found it among the live ones.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "fmi3Functions.h"
#include "slave.hpp"

namespace riapc_fmu {
namespace fmi3 {

/// The FMI 3.0 type of a variable (the functions that get/set it: fmi3GetFloat64, ...).
enum class Kind { Float32, Float64, Int8, UInt8, Int16, UInt16, Int32, UInt32, Int64, UInt64, Boolean, String, Binary, Clock };
/// "Float64"; an Int64 variable of ours is always an enumeration ("Enumeration").
const char* kind_name(Kind k);

/// One FMI 3.0 instance (fmi3Instance points to one).
struct Instance {
  std::unique_ptr<Slave> slave;
  fmi2CallbackFunctions callbacks{};  // the Slave's logger: `adapter` (componentEnvironment = this)
  fmi3InstanceEnvironment environment = nullptr;
  fmi3LogMessageCallback log_message = nullptr;
  /// vr3 -> the scalars' FMI 2.0-style value references (resources/variables.txt `<k>`), element order.
  std::map<unsigned, std::vector<fmi2ValueReference>> scalars;
  std::vector<fmi2ValueReference> ks;  // scratch: the scalars of one call
  std::vector<int> ints;               // scratch: Int64 / Boolean conversions
  void build_scalars();
};

/// The fmi2 logger the Slave calls, passing its text to the host's fmi3LogMessageCallback (the
/// text unescaped from the printf format the Slave gives, every '#' doubled: FMI 3.0's escape).
void adapter(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status, fmi2String category, fmi2String message, ...);
/// A message without an instance (a failed instantiation), as `adapter` sends it.
void log_to(fmi3LogMessageCallback log, fmi3InstanceEnvironment env, const char* instance, fmi3Status status, const std::string& msg);

/// The Slave's modes as mask bits (Mode's values): I, C(onfiguration), N, S, T.
constexpr unsigned I = static_cast<unsigned>(Mode::instantiated), C = static_cast<unsigned>(Mode::configuration),
                   N = static_cast<unsigned>(Mode::initialization), S = static_cast<unsigned>(Mode::stepping),
                   T = static_cast<unsigned>(Mode::terminated), kAny = I | C | N | S | T;
/// fmi3OK when the instance's state is in `mask`, else fmi3Error with a message naming the states
/// FMI 3.0 allows `call` in (`shown`; 0: `mask`) and, if given, `why` this FMU accepts fewer; a state
/// that is shown but not in `mask` is refused with `why` alone (fmi3EnterConfigurationMode in Step Mode).
fmi3Status allowed(const Slave& s, const char* call, unsigned mask, unsigned shown = 0, const char* why = nullptr);

inline fmi3Status status3(fmi2Status st) { return static_cast<fmi3Status>(st); }  // the same values 0..4

// Get / set: `vr` are FMI 3.0 value references; every array expands to its elements in order and
// `nValues` must equal their sum; a set stores nothing unless every value passes (the Slave's set
// is all or nothing, called once with all scalars).
fmi3Status get_float64(Instance& in, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[], size_t nValues);
fmi3Status set_float64(Instance& in, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 values[], size_t nValues);
fmi3Status get_int32(Instance& in, const fmi3ValueReference vr[], size_t nvr, fmi3Int32 values[], size_t nValues);
fmi3Status set_int32(Instance& in, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 values[], size_t nValues);
fmi3Status get_int64(Instance& in, const fmi3ValueReference vr[], size_t nvr, fmi3Int64 values[], size_t nValues);
fmi3Status set_int64(Instance& in, const fmi3ValueReference vr[], size_t nvr, const fmi3Int64 values[], size_t nValues);
fmi3Status get_uint64(Instance& in, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 values[], size_t nValues);
fmi3Status set_uint64(Instance& in, const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 values[], size_t nValues);
fmi3Status get_boolean(Instance& in, const fmi3ValueReference vr[], size_t nvr, fmi3Boolean values[], size_t nValues);
fmi3Status set_boolean(Instance& in, const fmi3ValueReference vr[], size_t nvr, const fmi3Boolean values[], size_t nValues);
fmi3Status get_string(Instance& in, const fmi3ValueReference vr[], size_t nvr, fmi3String values[], size_t nValues);
fmi3Status set_string(Instance& in, const fmi3ValueReference vr[], size_t nvr, const fmi3String values[], size_t nValues);
/// Float32, Int8, UInt8, Int16, UInt16, UInt32, Binary (no variable of ours has these types):
/// fmi3OK for no value references, else fmi3Error naming the variable's type.
fmi3Status no_such_type(Instance& in, Kind want, bool set, const fmi3ValueReference vr[], size_t nvr, size_t nValues);

/// fmi3DoStep: the Slave's step and the out-arguments (no NULL accepted; lastSuccessfulTime is the
/// instance's time after the call: t + h on fmi3OK, where it was on fmi3Discard).
fmi3Status do_step(Instance& in, fmi3Float64 t, fmi3Float64 h, fmi3Boolean no_set_prior, fmi3Boolean* event_handling_needed,
                   fmi3Boolean* terminate_simulation, fmi3Boolean* early_return, fmi3Float64* last_successful_time);

}  // namespace fmi3
}  // namespace riapc_fmu
