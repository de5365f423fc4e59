// The FMI 3.0 C API of a native riapc FMU (Co-Simulation only), exported from the same binary as
// the FMI 2.0 one (fmi2_api.cpp): every function finds its instance among this layer's live ones,
// checks the FMI 3.0 state machine (the masks below, from the standard's Co-Simulation state
// machine: docs/native_fmu.md) and forwards to the Slave (slave.hpp) through fmi3_support.cpp; any
// C++ exception becomes fmi3Error with a message.  What the FMU does not support (Model Exchange,
// Scheduled Execution, clocks, Event Mode, derivatives, ...) answers fmi3Error naming the function
// and why.  Nothing a host can pass makes this return fmi3Fatal or throw across the C boundary.
#include <exception>
#include <memory>
#include <new>
#include <string>

#include "fmi3_support.hpp"
#include "live_set.hpp"

namespace {

using riapc_fmu::Slave;
using riapc_fmu::fmi3::Instance;
namespace f3 = riapc_fmu::fmi3;
using f3::C;
using f3::I;
using f3::kAny;
using f3::N;
using f3::S;
using f3::T;

// The live FMI 3.0 instances of this binary, apart from the FMI 2.0 ones (live_set.hpp): one made by
// fmi2Instantiate is refused here without being dereferenced.
struct Fmi3Api;
riapc_fmu::LiveSet& live() { return riapc_fmu::LiveSet::of<Fmi3Api>(); }

Instance* instance_of(fmi3Instance c) {
  if (!live().contains(c)) return nullptr;
  return static_cast<Instance*>(c);
}

/// Find the instance, check the state (`mask`), run `f`; any C++ exception becomes fmi3Error.
template <class F>
fmi3Status guarded(fmi3Instance c, const char* call, unsigned mask, F&& f, unsigned shown = 0, const char* why = nullptr) {
  Instance* in = instance_of(c);
  if (in == nullptr) return fmi3Error;  // NULL, freed or foreign instance: nothing to log to
  Slave& s = *in->slave;
  try {
    const fmi3Status st = f3::allowed(s, call, mask, shown, why);
    if (st != fmi3OK) return st;
    return f(*in, s);
  } catch (const std::bad_alloc&) {
    return f3::status3(s.fail(fmi2Error, std::string(call) + ": out of memory"));
  } catch (const std::exception& e) {
    return f3::status3(s.fail(fmi2Error, std::string(call) + ": " + e.what()));
  } catch (...) {
    return f3::status3(s.fail(fmi2Error, std::string(call) + ": unknown error"));
  }
}

/// A function this FMU does not provide: fmi3Error with `why`, in every state, the instance unchanged.
fmi3Status refuse(fmi3Instance c, const char* call, const char* why) {
  return guarded(c, call, kAny, [&](Instance&, Slave& s) { return f3::status3(s.fail(fmi2Error, std::string(call) + ": " + why)); });
}

const char* const kNoME = "not provided: this FMU implements Co-Simulation only (no <ModelExchange> in modelDescription.xml)";
const char* const kNoClocks = "not provided: this FMU has no clocks (the controller's 1 ms sample is the communication step)";
const char* const kNoEvents =
    "not provided: this FMU has no Event Mode (hasEventMode = false; fmi3ExitInitializationMode enters Step Mode)";

}  // namespace

extern "C" {

FMI3_Export const char* fmi3GetVersion(void) { return fmi3Version; }

FMI3_Export fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String categories[]) {
  return guarded(c, "fmi3SetDebugLogging", kAny,
                 [&](Instance&, Slave& s) { return f3::status3(s.set_debug_logging(on ? fmi2True : fmi2False, n, categories)); });
}

// ------------------------------------------------------------------ instances
FMI3_Export fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String, fmi3String, fmi3Boolean, fmi3Boolean,
                                                      fmi3InstanceEnvironment env, fmi3LogMessageCallback log) {
  f3::log_to(log, env, instanceName, fmi3Error, std::string("fmi3InstantiateModelExchange: ") + kNoME);
  return nullptr;
}

FMI3_Export fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String, fmi3String, fmi3Boolean, fmi3Boolean,
                                                           fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                                           fmi3ClockUpdateCallback, fmi3LockPreemptionCallback,
                                                           fmi3UnlockPreemptionCallback) {
  f3::log_to(log, env, instanceName, fmi3Error,
             "fmi3InstantiateScheduledExecution: not provided: this FMU implements Co-Simulation only (no <ScheduledExecution> "
             "in modelDescription.xml)");
  return nullptr;
}

FMI3_Export fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                                     fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                                     fmi3Boolean earlyReturnAllowed, const fmi3ValueReference[],
                                                     size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment env,
                                                     fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback) {
  (void)visible;
  (void)earlyReturnAllowed;  // allowed: this FMU just never returns early
  const char* call = "fmi3InstantiateCoSimulation";
  try {
    bool blank = true;
    for (const char* p = instanceName; p != nullptr && *p != '\0'; ++p)
      blank = blank && (*p == ' ' || *p == '\t' || *p == '\n' || *p == '\r');
    if (blank) {
      f3::log_to(log, env, "?", fmi3Error, std::string(call) + ": instanceName is empty");
      return nullptr;
    }
    if (eventModeUsed) {
      f3::log_to(log, env, instanceName, fmi3Error,
                 std::string(call) + ": eventModeUsed = true, but this FMU has no Event Mode (hasEventMode = false)");
      return nullptr;
    }
    if (nRequiredIntermediateVariables > 0) {
      f3::log_to(log, env, instanceName, fmi3Error,
                 std::string(call) + ": nRequiredIntermediateVariables = " + std::to_string(nRequiredIntermediateVariables) +
                     ", but no variable of this FMU has intermediateUpdate = true (providesIntermediateUpdate = false)");
      return nullptr;
    }
    auto in = std::make_unique<Instance>();
    in->environment = env;
    in->log_message = log;
    in->callbacks.logger = f3::adapter;
    in->callbacks.componentEnvironment = in.get();
    std::string error;
    in->slave = riapc_fmu::create_slave(instanceName, resourcePath ? resourcePath : "", instantiationToken, &in->callbacks,
                                        loggingOn, error, 3);
    if (!in->slave) {
      f3::log_to(log, env, instanceName, fmi3Error, std::string(call) + ": " + error);
      return nullptr;
    }
    in->build_scalars();
    live().insert(in.get());
    return in.release();
  } catch (const std::exception& e) {
    f3::log_to(log, env, instanceName, fmi3Error, std::string(call) + ": " + e.what());
  } catch (...) {
    f3::log_to(log, env, instanceName, fmi3Error, std::string(call) + ": unknown error");
  }
  return nullptr;
}

FMI3_Export void fmi3FreeInstance(fmi3Instance c) {
  {
    if (!live().erase(c)) return;  // not an FMI 3.0 instance of this binary (or freed twice)
  }
  try {
    delete static_cast<Instance*>(c);  // the Slave frees every FMU state it still holds
  } catch (...) {
  }
}

// ------------------------------------------------------------------ life cycle
FMI3_Export fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                                   fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
  return guarded(c, "fmi3EnterInitializationMode", I, [&](Instance&, Slave& s) {
    return f3::status3(s.setup_and_enter_initialization_mode(toleranceDefined ? fmi2True : fmi2False, tolerance, startTime,
                                                             stopTimeDefined ? fmi2True : fmi2False, stopTime));
  });
}
FMI3_Export fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
  return guarded(c, "fmi3ExitInitializationMode", N, [&](Instance&, Slave& s) { return f3::status3(s.exit_initialization_mode()); });
}
FMI3_Export fmi3Status fmi3EnterEventMode(fmi3Instance c) { return refuse(c, "fmi3EnterEventMode", kNoEvents); }
FMI3_Export fmi3Status fmi3Terminate(fmi3Instance c) {
  // Initialized super state: Step Mode here (not from Initialization Mode, as in FMI 2.0)
  return guarded(c, "fmi3Terminate", S, [&](Instance&, Slave& s) { return f3::status3(s.terminate()); });
}
FMI3_Export fmi3Status fmi3Reset(fmi3Instance c) {
  return guarded(c, "fmi3Reset", kAny, [&](Instance&, Slave& s) { return f3::status3(s.reset()); });
}

FMI3_Export fmi3Status fmi3EnterConfigurationMode(fmi3Instance c) {
  // From Instantiated only: FMI 3.0 also allows it in Step Mode, to enter Reconfiguration Mode, which
  // exists only for a tunable structural parameter (n_joints is fixed).
  return guarded(
      c, "fmi3EnterConfigurationMode", I,
      [&](Instance&, Slave& s) {
        s.set_configuration_mode(true);
        return fmi3OK;
      },
      I | S, "this FMU offers no Reconfiguration Mode (from Step Mode): it has no tunable structural parameter (n_joints is fixed)");
}
FMI3_Export fmi3Status fmi3ExitConfigurationMode(fmi3Instance c) {
  return guarded(c, "fmi3ExitConfigurationMode", C, [&](Instance&, Slave& s) {
    s.set_configuration_mode(false);
    return fmi3OK;
  });
}

// ------------------------------------------------------------------ get / set
// Get: Instantiated (start values), Initialization Mode, Step Mode, Terminated; not in Configuration
// Mode.  Set: Instantiated, Initialization Mode, Step Mode (which variables: Slave::check_set) and,
// for the structural parameter only, Configuration Mode; not in Terminated.  A refused set other
// than fmi3SetUInt64 names Configuration Mode only with that restriction (kSetShown, kSetWhy).
constexpr unsigned kGet = I | N | S | T, kSet = I | C | N | S, kSetShown = I | N | S;
const char* const kSetWhy = "in Configuration Mode only for a structural parameter: here n_joints, set with fmi3SetUInt64";

#define RIAPC_GET3(NAME, T3, FN)                                                                                         \
  FMI3_Export fmi3Status NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, T3 values[], size_t nValues) { \
    return guarded(c, #NAME, kGet, [&](Instance& in, Slave&) { return f3::FN(in, vr, nvr, values, nValues); });      \
  }
#define RIAPC_SET3(NAME, T3, FN, SHOWN, WHY)                                                                                             \
  FMI3_Export fmi3Status NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const T3 values[], size_t nValues) { \
    return guarded(                                                                                                          \
        c, #NAME, kSet, [&](Instance& in, Slave&) { return f3::FN(in, vr, nvr, values, nValues); }, SHOWN, WHY);                   \
  }
#define RIAPC_NONE3(NAME, T3, KIND, SET, MASK, SHOWN, WHY)                                                                        \
  FMI3_Export fmi3Status NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, T3 values[], size_t nValues) { \
    (void)values;                                                                                                       \
    return guarded(                                                                                                     \
        c, #NAME, MASK, [&](Instance& in, Slave&) { return f3::no_such_type(in, f3::Kind::KIND, SET, vr, nvr, nValues); }, \
        SHOWN, WHY);                                                                                                    \
  }

RIAPC_GET3(fmi3GetFloat64, fmi3Float64, get_float64)
RIAPC_GET3(fmi3GetInt32, fmi3Int32, get_int32)
RIAPC_GET3(fmi3GetInt64, fmi3Int64, get_int64)
RIAPC_GET3(fmi3GetUInt64, fmi3UInt64, get_uint64)
RIAPC_GET3(fmi3GetBoolean, fmi3Boolean, get_boolean)
RIAPC_GET3(fmi3GetString, fmi3String, get_string)
RIAPC_SET3(fmi3SetFloat64, fmi3Float64, set_float64, kSetShown, kSetWhy)
RIAPC_SET3(fmi3SetInt32, fmi3Int32, set_int32, kSetShown, kSetWhy)
RIAPC_SET3(fmi3SetInt64, fmi3Int64, set_int64, kSetShown, kSetWhy)
RIAPC_SET3(fmi3SetUInt64, fmi3UInt64, set_uint64, 0, nullptr)
RIAPC_SET3(fmi3SetBoolean, fmi3Boolean, set_boolean, kSetShown, kSetWhy)
RIAPC_SET3(fmi3SetString, fmi3String, set_string, kSetShown, kSetWhy)
// No variable of these types: fmi3OK for no value references, else fmi3Error naming the variable's type.
RIAPC_NONE3(fmi3GetFloat32, fmi3Float32, Float32, false, kGet, 0, nullptr)
RIAPC_NONE3(fmi3GetInt8, fmi3Int8, Int8, false, kGet, 0, nullptr)
RIAPC_NONE3(fmi3GetUInt8, fmi3UInt8, UInt8, false, kGet, 0, nullptr)
RIAPC_NONE3(fmi3GetInt16, fmi3Int16, Int16, false, kGet, 0, nullptr)
RIAPC_NONE3(fmi3GetUInt16, fmi3UInt16, UInt16, false, kGet, 0, nullptr)
RIAPC_NONE3(fmi3GetUInt32, fmi3UInt32, UInt32, false, kGet, 0, nullptr)
RIAPC_NONE3(fmi3SetFloat32, const fmi3Float32, Float32, true, kSet, kSetShown, kSetWhy)
RIAPC_NONE3(fmi3SetInt8, const fmi3Int8, Int8, true, kSet, kSetShown, kSetWhy)
RIAPC_NONE3(fmi3SetUInt8, const fmi3UInt8, UInt8, true, kSet, kSetShown, kSetWhy)
RIAPC_NONE3(fmi3SetInt16, const fmi3Int16, Int16, true, kSet, kSetShown, kSetWhy)
RIAPC_NONE3(fmi3SetUInt16, const fmi3UInt16, UInt16, true, kSet, kSetShown, kSetWhy)
RIAPC_NONE3(fmi3SetUInt32, const fmi3UInt32, UInt32, true, kSet, kSetShown, kSetWhy)
#undef RIAPC_GET3
#undef RIAPC_SET3
#undef RIAPC_NONE3

FMI3_Export fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, size_t valueSizes[],
                                     fmi3Binary values[], size_t nValues) {
  return guarded(c, "fmi3GetBinary", kGet,
                 [&](Instance& in, Slave&) { return f3::no_such_type(in, f3::Kind::Binary, false, vr, nvr, nValues); });
}
FMI3_Export fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const size_t valueSizes[],
                                     const fmi3Binary values[], size_t nValues) {
  return guarded(
      c, "fmi3SetBinary", kSet, [&](Instance& in, Slave&) { return f3::no_such_type(in, f3::Kind::Binary, true, vr, nvr, nValues); },
      kSetShown, kSetWhy);
}
FMI3_Export fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference[], size_t, fmi3Clock[]) {
  return refuse(c, "fmi3GetClock", kNoClocks);
}
FMI3_Export fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference[], size_t, const fmi3Clock[]) {
  return refuse(c, "fmi3SetClock", kNoClocks);
}

// ------------------------------------------------------------------ dependencies, derivatives
FMI3_Export fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference, size_t*) {
  return refuse(c, "fmi3GetNumberOfVariableDependencies",
                "not provided (providesPerElementDependencies = false; the dependencies are in <ModelStructure>)");
}
FMI3_Export fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference, size_t[], fmi3ValueReference[], size_t[],
                                                   fmi3DependencyKind[], size_t) {
  return refuse(c, "fmi3GetVariableDependencies",
                "not provided (providesPerElementDependencies = false; the dependencies are in <ModelStructure>)");
}
FMI3_Export fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference[], size_t, const fmi3ValueReference[],
                                                    size_t, const fmi3Float64[], size_t, fmi3Float64[], size_t) {
  return refuse(c, "fmi3GetDirectionalDerivative", "not provided (providesDirectionalDerivatives = false)");
}
FMI3_Export fmi3Status fmi3GetAdjointDerivative(fmi3Instance c, const fmi3ValueReference[], size_t, const fmi3ValueReference[],
                                                size_t, const fmi3Float64[], size_t, fmi3Float64[], size_t) {
  return refuse(c, "fmi3GetAdjointDerivative", "not provided (providesAdjointDerivatives = false)");
}
FMI3_Export fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference[], size_t, const fmi3Int32[], fmi3Float64[],
                                                size_t) {
  return refuse(c, "fmi3GetOutputDerivatives", "not provided (maxOutputDerivativeOrder = 0)");
}

// ------------------------------------------------------------------ FMU state: every state (FMU State Settable)
FMI3_Export fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState* state) {
  return guarded(c, "fmi3GetFMUState", kAny, [&](Instance&, Slave& s) { return f3::status3(s.get_fmu_state(state)); });
}
FMI3_Export fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState state) {
  return guarded(c, "fmi3SetFMUState", kAny, [&](Instance&, Slave& s) { return f3::status3(s.set_fmu_state(state)); });
}
FMI3_Export fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState* state) {
  return guarded(c, "fmi3FreeFMUState", kAny, [&](Instance&, Slave& s) { return f3::status3(s.free_fmu_state(state)); });
}
FMI3_Export fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState state, size_t* size) {
  return guarded(c, "fmi3SerializedFMUStateSize", kAny, [&](Instance&, Slave& s) { return f3::status3(s.serialized_size(state, size)); });
}
FMI3_Export fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState state, fmi3Byte serializedState[], size_t size) {
  return guarded(c, "fmi3SerializeFMUState", kAny, [&](Instance&, Slave& s) {
    return f3::status3(s.serialize(state, reinterpret_cast<fmi2Byte*>(serializedState), size));
  });
}
FMI3_Export fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte serializedState[], size_t size, fmi3FMUState* state) {
  return guarded(c, "fmi3DeserializeFMUState", kAny, [&](Instance&, Slave& s) {
    return f3::status3(s.deserialize(reinterpret_cast<const fmi2Byte*>(serializedState), size, state));
  });
}

// ------------------------------------------------------------------ clocks (none)
FMI3_Export fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference[], size_t, fmi3Float64[], fmi3IntervalQualifier[]) {
  return refuse(c, "fmi3GetIntervalDecimal", kNoClocks);
}
FMI3_Export fmi3Status fmi3GetIntervalFraction(fmi3Instance c, const fmi3ValueReference[], size_t, fmi3UInt64[], fmi3UInt64[],
                                               fmi3IntervalQualifier[]) {
  return refuse(c, "fmi3GetIntervalFraction", kNoClocks);
}
FMI3_Export fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference[], size_t, fmi3Float64[]) {
  return refuse(c, "fmi3GetShiftDecimal", kNoClocks);
}
FMI3_Export fmi3Status fmi3GetShiftFraction(fmi3Instance c, const fmi3ValueReference[], size_t, fmi3UInt64[], fmi3UInt64[]) {
  return refuse(c, "fmi3GetShiftFraction", kNoClocks);
}
FMI3_Export fmi3Status fmi3SetIntervalDecimal(fmi3Instance c, const fmi3ValueReference[], size_t, const fmi3Float64[]) {
  return refuse(c, "fmi3SetIntervalDecimal", kNoClocks);
}
FMI3_Export fmi3Status fmi3SetIntervalFraction(fmi3Instance c, const fmi3ValueReference[], size_t, const fmi3UInt64[], const fmi3UInt64[]) {
  return refuse(c, "fmi3SetIntervalFraction", kNoClocks);
}
FMI3_Export fmi3Status fmi3SetShiftDecimal(fmi3Instance c, const fmi3ValueReference[], size_t, const fmi3Float64[]) {
  return refuse(c, "fmi3SetShiftDecimal", kNoClocks);
}
FMI3_Export fmi3Status fmi3SetShiftFraction(fmi3Instance c, const fmi3ValueReference[], size_t, const fmi3UInt64[], const fmi3UInt64[]) {
  return refuse(c, "fmi3SetShiftFraction", kNoClocks);
}
FMI3_Export fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c) { return refuse(c, "fmi3EvaluateDiscreteStates", kNoEvents); }
FMI3_Export fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean*, fmi3Boolean*, fmi3Boolean*, fmi3Boolean*, fmi3Boolean*,
                                                fmi3Float64*) {
  return refuse(c, "fmi3UpdateDiscreteStates", kNoEvents);
}

// ------------------------------------------------------------------ Model Exchange (none)
FMI3_Export fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) { return refuse(c, "fmi3EnterContinuousTimeMode", kNoME); }
FMI3_Export fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean, fmi3Boolean*, fmi3Boolean*) {
  return refuse(c, "fmi3CompletedIntegratorStep", kNoME);
}
FMI3_Export fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64) { return refuse(c, "fmi3SetTime", kNoME); }
FMI3_Export fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64[], size_t) {
  return refuse(c, "fmi3SetContinuousStates", kNoME);
}
FMI3_Export fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64[], size_t) {
  return refuse(c, "fmi3GetContinuousStateDerivatives", kNoME);
}
FMI3_Export fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64[], size_t) { return refuse(c, "fmi3GetEventIndicators", kNoME); }
FMI3_Export fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64[], size_t) {
  return refuse(c, "fmi3GetContinuousStates", kNoME);
}
FMI3_Export fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64[], size_t) {
  return refuse(c, "fmi3GetNominalsOfContinuousStates", kNoME);
}
FMI3_Export fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t*) {
  return refuse(c, "fmi3GetNumberOfEventIndicators", kNoME);
}
FMI3_Export fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t*) {
  return refuse(c, "fmi3GetNumberOfContinuousStates", kNoME);
}

// ------------------------------------------------------------------ Co-Simulation
FMI3_Export fmi3Status fmi3EnterStepMode(fmi3Instance c) { return refuse(c, "fmi3EnterStepMode", kNoEvents); }
FMI3_Export fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                                  fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean* eventHandlingNeeded,
                                  fmi3Boolean* terminateSimulation, fmi3Boolean* earlyReturn, fmi3Float64* lastSuccessfulTime) {
  return guarded(c, "fmi3DoStep", S, [&](Instance& in, Slave&) {
    return f3::do_step(in, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint, eventHandlingNeeded,
                       terminateSimulation, earlyReturn, lastSuccessfulTime);
  });
}
FMI3_Export fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference, fmi3Float64) {
  return refuse(c, "fmi3ActivateModelPartition", "not provided: Scheduled Execution only (this FMU implements Co-Simulation only)");
}

}  // extern "C"
