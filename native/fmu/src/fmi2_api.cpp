// The FMI 2.0 Co-Simulation C API of a native riapc FMU: every function checks its component,
// forwards to the Slave (slave.hpp) and turns any C++ exception into fmi2Error with a message.
// Nothing a host can pass makes this return fmi2Fatal or throw across the C boundary.
// Which model a binary holds is linked in (controller_slave.cpp or plant_slave.cpp: create_slave).
#include <cstdint>
#include <exception>
#include <memory>
#include <new>
#include <string>

#include "fmi2Functions.h"
#include "live_set.hpp"
#include "slave.hpp"

namespace {

using riapc_fmu::Call;
using riapc_fmu::Slave;

struct Component {
  std::unique_ptr<Slave> slave;
  fmi2CallbackFunctions callbacks;  // a copy: the host's struct need not outlive fmi2Instantiate
};

// The live FMI 2.0 instances of this binary (live_set.hpp: a handle is looked up before it is used).
struct Fmi2Api;
riapc_fmu::LiveSet& live() { return riapc_fmu::LiveSet::of<Fmi2Api>(); }

Slave* slave_of(fmi2Component c) {
  if (!live().contains(c)) return nullptr;
  return static_cast<Component*>(c)->slave.get();
}

void host_log(const fmi2CallbackFunctions* cb, const char* instance, fmi2Status status, const std::string& msg) {
  if (cb == nullptr || cb->logger == nullptr) return;
  // The message names the instance clipped to 200 bytes (host text); the logger gets the host's own name.
  const std::string text = riapc_fmu::format_safe(riapc_fmu::clip(instance ? instance : "?") + ": " + msg);
  cb->logger(cb->componentEnvironment, instance ? instance : "?", status, "logStatusError", text.c_str());
}

/// Check the component and the state-machine table (Slave::allowed), then run `f`; any C++
/// exception becomes fmi2Error with a message.
template <class F>
fmi2Status guarded(fmi2Component c, Call which, F&& f) {
  Slave* s = slave_of(c);
  if (s == nullptr) return fmi2Error;  // NULL, freed or foreign component: nothing to log to
  const char* call = riapc_fmu::call_name(which);
  try {
    const fmi2Status st = s->allowed(which);
    if (st != fmi2OK) return st;
    return f(*s);
  } catch (const std::bad_alloc&) {
    return s->fail(fmi2Error, std::string(call) + ": out of memory");
  } catch (const std::exception& e) {
    return s->fail(fmi2Error, std::string(call) + ": " + e.what());
  } catch (...) {
    return s->fail(fmi2Error, std::string(call) + ": unknown error");
  }
}

}  // namespace

extern "C" {

FMI2_Export const char* fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
FMI2_Export const char* fmi2GetVersion(void) { return fmi2Version; }

FMI2_Export fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                          fmi2String fmuResourceLocation, const fmi2CallbackFunctions* functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn) {
  (void)visible;
  const char* name = instanceName ? instanceName : "";
  try {
    if (functions == nullptr) return nullptr;  // no logger to report to
    if (instanceName == nullptr || *instanceName == '\0') {
      host_log(functions, "?", fmi2Error, "fmi2Instantiate: instanceName is empty");
      return nullptr;
    }
    if (fmuType != fmi2CoSimulation) {
      host_log(functions, name, fmi2Error, "fmi2Instantiate: this FMU implements Co-Simulation only (fmuType = fmi2CoSimulation)");
      return nullptr;
    }
    auto comp = std::make_unique<Component>();
    comp->callbacks = *functions;
    std::string error;
    comp->slave = riapc_fmu::create_slave(name, fmuResourceLocation ? fmuResourceLocation : "", fmuGUID, &comp->callbacks,
                                          loggingOn != fmi2False, error, 2);
    if (!comp->slave) {
      host_log(functions, name, fmi2Error, "fmi2Instantiate: " + error);
      return nullptr;
    }
    live().insert(comp.get());
    return comp.release();
  } catch (const std::exception& e) {
    host_log(functions, name, fmi2Error, std::string("fmi2Instantiate: ") + e.what());
  } catch (...) {
    host_log(functions, name, fmi2Error, "fmi2Instantiate: unknown error");
  }
  return nullptr;
}

FMI2_Export void fmi2FreeInstance(fmi2Component c) {
  {
    if (!live().erase(c)) return;  // not an instance of this binary (or freed twice)
  }
  try {
    delete static_cast<Component*>(c);  // the Slave frees every FMU state it still holds
  } catch (...) {
  }
}

FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String categories[]) {
  return guarded(c, Call::SetDebugLogging, [&](Slave& s) { return s.set_debug_logging(on, n, categories); });
}
FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol, fmi2Real start,
                                           fmi2Boolean stopDefined, fmi2Real stop) {
  return guarded(c, Call::SetupExperiment, [&](Slave& s) { return s.setup_experiment(tolDefined, tol, start, stopDefined, stop); });
}
FMI2_Export fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
  return guarded(c, Call::EnterInitializationMode, [&](Slave& s) { return s.enter_initialization_mode(); });
}
FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
  return guarded(c, Call::ExitInitializationMode, [&](Slave& s) { return s.exit_initialization_mode(); });
}
FMI2_Export fmi2Status fmi2Terminate(fmi2Component c) {
  return guarded(c, Call::Terminate, [&](Slave& s) { return s.terminate(); });
}
FMI2_Export fmi2Status fmi2Reset(fmi2Component c) {
  return guarded(c, Call::Reset, [&](Slave& s) { return s.reset(); });
}

FMI2_Export fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real value[]) {
  return guarded(c, Call::GetReal, [&](Slave& s) { return s.get_real(vr, n, value); });
}
FMI2_Export fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer value[]) {
  return guarded(c, Call::GetInteger, [&](Slave& s) { return s.get_integer(vr, n, value); });
}
FMI2_Export fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean value[]) {
  return guarded(c, Call::GetBoolean, [&](Slave& s) { return s.get_boolean(vr, n, value); });
}
FMI2_Export fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String value[]) {
  return guarded(c, Call::GetString, [&](Slave& s) { return s.get_string(vr, n, value); });
}
FMI2_Export fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real value[]) {
  return guarded(c, Call::SetReal, [&](Slave& s) { return s.set_real(vr, n, value); });
}
FMI2_Export fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer value[]) {
  return guarded(c, Call::SetInteger, [&](Slave& s) { return s.set_integer(vr, n, value); });
}
FMI2_Export fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean value[]) {
  return guarded(c, Call::SetBoolean, [&](Slave& s) { return s.set_boolean(vr, n, value); });
}
FMI2_Export fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String value[]) {
  return guarded(c, Call::SetString, [&](Slave& s) { return s.set_string(vr, n, value); });
}

FMI2_Export fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate* state) {
  return guarded(c, Call::GetFMUstate, [&](Slave& s) { return s.get_fmu_state(state); });
}
FMI2_Export fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
  return guarded(c, Call::SetFMUstate, [&](Slave& s) { return s.set_fmu_state(state); });
}
FMI2_Export fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate* state) {
  return guarded(c, Call::FreeFMUstate, [&](Slave& s) { return s.free_fmu_state(state); });
}
FMI2_Export fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t* size) {
  return guarded(c, Call::SerializedFMUstateSize, [&](Slave& s) { return s.serialized_size(state, size); });
}
FMI2_Export fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte out[], size_t size) {
  return guarded(c, Call::SerializeFMUstate, [&](Slave& s) { return s.serialize(state, out, size); });
}
FMI2_Export fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte in[], size_t size, fmi2FMUstate* state) {
  return guarded(c, Call::DeSerializeFMUstate, [&](Slave& s) { return s.deserialize(in, size, state); });
}

FMI2_Export fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference[], size_t,
                                                    const fmi2ValueReference[], size_t, const fmi2Real[], fmi2Real[]) {
  return guarded(c, Call::GetDirectionalDerivative, [&](Slave& s) {
    return s.fail(fmi2Error, "fmi2GetDirectionalDerivative: not provided (providesDirectionalDerivative = false)");
  });
}

// ---- Co-Simulation
FMI2_Export fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference[], size_t, const fmi2Integer[],
                                                   const fmi2Real[]) {
  return guarded(c, Call::SetRealInputDerivatives, [&](Slave& s) {
    return s.fail(fmi2Error, "fmi2SetRealInputDerivatives: not supported (canInterpolateInputs = false)");
  });
}
FMI2_Export fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference[], size_t, const fmi2Integer[],
                                                    fmi2Real[]) {
  return guarded(c, Call::GetRealOutputDerivatives, [&](Slave& s) {
    return s.fail(fmi2Error, "fmi2GetRealOutputDerivatives: not supported (maxOutputDerivativeOrder = 0)");
  });
}
FMI2_Export fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
  return guarded(c, Call::DoStep, [&](Slave& s) { return s.do_step(t, h, noSetFMUStatePriorToCurrentPoint); });
}
FMI2_Export fmi2Status fmi2CancelStep(fmi2Component c) {
  return guarded(c, Call::CancelStep, [&](Slave& s) { return s.cancel_step(); });
}
FMI2_Export fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status* value) {
  return guarded(c, Call::GetStatus, [&](Slave& s) { return s.get_status(k, value); });
}
FMI2_Export fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real* value) {
  return guarded(c, Call::GetRealStatus, [&](Slave& s) { return s.get_real_status(k, value); });
}
FMI2_Export fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer* value) {
  return guarded(c, Call::GetIntegerStatus, [&](Slave& s) { return s.get_integer_status(k, value); });
}
FMI2_Export fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean* value) {
  return guarded(c, Call::GetBooleanStatus, [&](Slave& s) { return s.get_boolean_status(k, value); });
}
FMI2_Export fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String* value) {
  return guarded(c, Call::GetStringStatus, [&](Slave& s) { return s.get_string_status(k, value); });
}

}  // extern "C"
