"""The closed loop's wiring by name: which variables the master exchanges and records, in buffers built once.

:func:`wire` resolves :data:`riapc.fmi.interfaces.CONNECTIONS` and :data:`TRACE_SOURCES` in the two
instances' model descriptions into the value-reference buffers of :mod:`riapc.fmi.buffers` that
:class:`riapc.fmi.master.CoSimulation` steps with: each FMU's output buffer starts with the sources
of its connections and the receiving FMU's input buffer holds the destinations in the same order,
so one copy moves them.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from riapc.errors import CosimParameterError
from riapc.fmi.buffers import BooleanBuffer, RealBuffer
from riapc.fmi.interfaces import CONNECTIONS

__all__ = ["TRACE_SOURCES", "MEASURED", "REFERENCE_INPUTS", "Wiring", "wire"]

#: Trace field -> (FMU, variable base name) recorded each step (the plant's true state, not what sensors read).
TRACE_SOURCES = {
    "q": ("plant", "q_true"), "qd": ("plant", "qd_true"), "ee_pos": ("plant", "ee_pos"),
    "tau_applied": ("plant", "tau_applied"), "saturated": ("plant", "saturated"),
    "tau": ("controller", "tau"), "alpha": ("controller", "alpha"), "rho": ("controller", "rho"),
    "feasible": ("controller", "feasible"),
}  # fmt: skip
_BOOLEAN_FIELDS = ("feasible", "saturated")
#: Plant outputs the sensors give (what the controller gets; the divergence check reads them).
MEASURED = ("q", "qd")
#: Controller inputs of an external reference sample: variable base name -> Reference attribute.
REFERENCE_INPUTS = {"q_ref": "q", "qd_ref": "qd", "qdd_ref": "qdd"}


class Wiring(NamedTuple):
    """The buffers of one controller + plant pair (:func:`wire`)."""

    p_out: RealBuffer  #: plant outputs: the sources to the controller first, then the recorded and measured rest
    c_out: RealBuffer  #: controller outputs: the sources to the plant (tau) first, then the recorded rest
    c_in: RealBuffer  #: controller inputs from the plant, in the order of p_out's start
    p_in: RealBuffer  #: plant inputs from the controller, in the order of c_out's start
    c_ref: RealBuffer  #: controller inputs of an external reference sample (REFERENCE_INPUTS)
    c_b: BooleanBuffer  #: the controller's "feasible"
    p_b: BooleanBuffer  #: the plant's "saturated"
    n_joints: int


def wire(c: Any, p: Any) -> Wiring:
    """The buffers of the controller instance ``c`` and the plant instance ``p`` (:mod:`riapc.fmi.calls3` instances).

    Raises
    ------
    CosimParameterError
        A connection joins variables of different lengths.
    """
    fmus = {"controller": c, "plant": p}
    # Connections by name: each FMU's output buffer starts with the sources of its connections
    # and the receiving FMU's input buffer holds the destinations in the same order.
    wires = {(fr, to): [(a, b) for f, a, t, b in CONNECTIONS if (f, t) == (fr, to)] for fr, to in
             (("plant", "controller"), ("controller", "plant"))}  # fmt: skip
    for (fr, to), pairs in wires.items():
        for a, b in pairs:
            na, nb = fmus[fr].layout(a)[1], fmus[to].layout(b)[1]
            if na != nb:
                raise CosimParameterError(f"{fr}.{a} has {na} elements, {to}.{b} {nb}")
    real = {el: [b for f, (el2, b) in TRACE_SOURCES.items() if el2 == el and f not in _BOOLEAN_FIELDS] for el in fmus}
    p_src = [a for a, _ in wires[("plant", "controller")]]
    c_src = [a for a, _ in wires[("controller", "plant")]]
    p_rest = [b for b in real["plant"] + list(MEASURED) if b not in p_src]
    p_out = RealBuffer(p, p_src + list(dict.fromkeys(p_rest)))
    c_out = RealBuffer(c, c_src + [b for b in real["controller"] if b not in c_src])
    c_in = RealBuffer(c, [b for _, b in wires[("plant", "controller")]])
    p_in = RealBuffer(p, [b for _, b in wires[("controller", "plant")]])
    c_ref = RealBuffer(c, list(REFERENCE_INPUTS))
    c_b = BooleanBuffer(c, TRACE_SOURCES["feasible"][1])
    p_b = BooleanBuffer(p, TRACE_SOURCES["saturated"][1])
    n_joints = p.layout(TRACE_SOURCES["q"][1])[1]
    return Wiring(p_out, c_out, c_in, p_in, c_ref, c_b, p_b, n_joints)
