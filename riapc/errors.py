"""The one error hierarchy of riapc: :class:`RiapcError` (a ``ValueError``) and its domain subclasses.

Everything a user or a host can get wrong (a setting, a scenario file, a reference, a controller
input, an FMU parameter or call, a sweep file) raises a subclass of :class:`RiapcError`; the CLI
turns exactly these (and file errors) into one-line messages with exit status 2.  Any other
exception is a bug in riapc and keeps its traceback.  The two errors that carry a partial trace
live beside the trace they carry and are under this root too, also ``RuntimeError`` for older
callers: :class:`riapc.sim.simulate.DivergenceError` (the closed loop left the meaningful range)
and :class:`riapc.fmi.calls.CosimError` (a co-simulation that cannot go on; an
:class:`FmuError`), with ``FmiCallError`` and ``StepDiscarded`` below it.
"""

from __future__ import annotations

__all__ = [
    "RiapcError",
    "SettingsError",
    "MissingExtraError",
    "ConventionError",
    "RiccatiError",
    "ControllerInputError",
    "RobotError",
    "PlantError",
    "PlantStepError",
    "TrajectoryError",
    "IKError",
    "ScenarioError",
    "RunnerError",
    "FmuScenarioError",
    "VerifyError",
    "FmuError",
    "FmuBuildError",
    "CosimParameterError",
    "SweepError",
]


class RiapcError(ValueError):
    """Base of every error riapc raises for bad input; the message names what is wrong."""


# ---------------------------------------------------------------- control
class SettingsError(RiapcError):
    """An impossible controller setting; the message names the field."""


class MissingExtraError(SettingsError):
    """A controller whose optional dependencies (an extra such as ``riapc[peers]``) are not installed;
    the message names the extra."""


class ConventionError(RiapcError):
    """A vector whose length does not fit the state order."""


class RiccatiError(RiapcError):
    """The DARE has no stabilising solution for these matrices."""


class ControllerInputError(RiapcError):
    """A measured state, reference sample or state blob with the wrong shape or a non-finite value."""


# ---------------------------------------------------------------- model
class RobotError(RiapcError):
    """An unknown arm, an unreadable URDF or an impossible perturbation."""


class PlantError(RiapcError):
    """An impossible plant setting, state or torque."""


class PlantStepError(PlantError):
    """A plant step whose result is not finite; the plant kept the state it had before the step."""


class TrajectoryError(RiapcError):
    """A reference trajectory that cannot be built or sampled."""



class IKError(TrajectoryError):
    """Inverse kinematics did not converge for a via point."""


# ---------------------------------------------------------------- experiments
class ScenarioError(RiapcError):
    """A scenario file that cannot be read or has an impossible entry."""


class RunnerError(RiapcError):
    """A ``riapc run`` request that cannot be carried out (unknown controller, unusable --out, ...)."""


class FmuScenarioError(RunnerError):
    """A scenario that the FMU engine cannot express through the FMUs' parameters."""


class VerifyError(RiapcError):
    """A verification request that cannot be carried out."""


class SweepError(RiapcError):
    """A sweep file or sweep request that cannot be carried out."""


# ---------------------------------------------------------------- fmi
class FmuError(RiapcError):
    """An FMU that cannot be built, loaded or driven."""


class FmuBuildError(FmuError):
    """An FMU that cannot be built."""


class CosimParameterError(FmuError):
    """Unknown or mistyped FMU parameter names/values, or parameters the FMU rejected at initialisation."""
