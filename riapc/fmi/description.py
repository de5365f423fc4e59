"""``modelDescription.xml``: the one place of riapc that parses it (standard library only, no fmpy).

FMI 2.0 and FMI 3.0 alike: an FMI 3.0 variable (``<Float64>``, ``<Int32>``, ...) is one
:class:`ScalarVariable` whose ``type`` is its element name and whose ``dimensions`` say its shape;
the ``guid`` of an FMI 3.0 description is its ``instantiationToken``.

:func:`parse` turns the XML text into an element tree (used by the build to complete it);
:func:`read` returns a :class:`ModelDescription` of an FMU file or extracted folder (used by the
master, the SSP writer and the parameter mapping).
"""

from __future__ import annotations

import dataclasses
import zipfile
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

from riapc.errors import FmuError

__all__ = ["ScalarVariable", "ModelDescription", "parse", "read", "read_xml"]


@dataclasses.dataclass(frozen=True)
class ScalarVariable:
    """One ``ScalarVariable`` of a model description."""

    name: str
    value_reference: int
    causality: str
    variability: str
    type: str
    """``"Real"``, ``"Integer"``, ``"Boolean"``, ``"String"`` or ``"Enumeration"``."""
    description: str
    start: str | None
    unit: str | None
    index: int
    """1-based position in ``ModelVariables`` (what ``ModelStructure`` refers to)."""
    items: tuple[tuple[str, int], ...] | None = None
    """An Enumeration's ``(item name, value)`` pairs from its ``declaredType`` (None otherwise)."""
    dimensions: tuple[tuple[int | None, int | None], ...] = ()
    """FMI 3.0: ``(start, valueReference)`` of each ``<Dimension>`` (an array); () for a scalar."""

    def item_value(self, name: str) -> int:
        """The value of the enumeration item ``name``.

        Raises
        ------
        FmuError
            Not an enumeration, or no such item (the message lists the items).
        """
        for item, value in self.items or ():
            if item == name:
                return value
        known = ", ".join(f"{a} ({b})" for a, b in self.items or ()) or "none: not an Enumeration"
        raise FmuError(f"{self.name}: {name!r} is not one of its items ({known})")


@dataclasses.dataclass(frozen=True)
class ModelDescription:
    """What riapc needs of a model description."""

    model_name: str
    guid: str
    model_identifier: str | None
    """The co-simulation ``modelIdentifier`` (None: no co-simulation interface)."""
    variables: tuple[ScalarVariable, ...]
    default_experiment: dict[str, float]
    fmi_version: str = "2.0"

    @property
    def by_name(self) -> dict[str, ScalarVariable]:
        """``{name: ScalarVariable}``."""
        return {v.name: v for v in self.variables}

    def names(self, name: str) -> list[str]:
        """``[name]`` if it is a scalar, else ``name[1]..name[k]`` (a vector base name); [] if neither."""
        by = self.by_name
        if name in by:
            return [name]
        out = []
        while f"{name}[{len(out) + 1}]" in by:
            out.append(f"{name}[{len(out) + 1}]")
        return out

    def as_dict(self) -> dict[str, dict[str, str]]:
        """``{name: {"causality": ..., "description": ...}}`` (the shape of the runner's variable maps)."""
        return {v.name: {"causality": v.causality, "description": v.description} for v in self.variables}


def parse(xml: bytes | str) -> ET.Element:
    """The root element of a model description.

    Raises
    ------
    FmuError
        Not XML, or not an ``fmiModelDescription``.
    """
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        raise FmuError(f"xml: not a model description ({exc})") from exc
    if root.tag != "fmiModelDescription":
        raise FmuError(f"xml: the root element is {root.tag!r}, not fmiModelDescription")
    return root


def read_xml(fmu: str | Path) -> bytes:
    """The ``modelDescription.xml`` bytes of an ``.fmu`` file or an extracted FMU folder.

    Raises
    ------
    FmuError
        Missing file, not a zip, no model description.
    """
    fmu = Path(fmu)
    try:
        if fmu.is_dir():
            return (fmu / "modelDescription.xml").read_bytes()
        with zipfile.ZipFile(fmu) as z:
            return z.read("modelDescription.xml")
    except (OSError, KeyError, zipfile.BadZipFile) as exc:
        raise FmuError(f"fmu: {fmu} is not a readable FMU ({exc})") from exc


def _enumerations(root: ET.Element) -> dict[str, tuple[tuple[str, int], ...]]:
    """``{type name: ((item name, value), ...)}`` of the enumeration types in ``TypeDefinitions``
    (FMI 2.0 ``SimpleType/Enumeration``, FMI 3.0 ``EnumerationType``)."""
    out = {}
    for st in root.findall("TypeDefinitions/*"):
        en = st.find("Enumeration") if st.tag == "SimpleType" else st if st.tag == "EnumerationType" else None
        if en is None:
            continue
        try:
            out[st.get("name", "")] = tuple((it.get("name", ""), int(it.get("value", ""))) for it in en.findall("Item"))
        except ValueError:
            raise FmuError(f"xml: enumeration {st.get('name')!r} has an item without an integer value") from None
    return out


def _variables(root: ET.Element) -> tuple[ScalarVariable, ...]:
    mv = root.find("ModelVariables")
    if mv is None:
        raise FmuError("xml: no ModelVariables element")
    enums = _enumerations(root)
    if root.get("fmiVersion", "").startswith("3."):
        return tuple(_variable3(el, index, enums) for index, el in enumerate(mv, start=1))
    out = []
    for index, sv in enumerate(mv.findall("ScalarVariable"), start=1):
        typed = next(iter(sv), None)
        try:
            vr = int(sv.get("valueReference", ""))
        except ValueError:
            raise FmuError(f"xml: variable {sv.get('name')!r} has no integer valueReference") from None
        out.append(ScalarVariable(
            name=sv.get("name", ""), value_reference=vr, causality=sv.get("causality", "local"),
            variability=sv.get("variability", "continuous"), type=typed.tag if typed is not None else "Real",
            description=sv.get("description", ""), start=None if typed is None else typed.get("start"),
            unit=None if typed is None else typed.get("unit"), index=index,
            items=enums.get(typed.get("declaredType", "")) if typed is not None and typed.tag == "Enumeration" else None,
        ))  # fmt: skip
    return tuple(out)


def _int(el: ET.Element, key: str) -> int | None:
    try:
        return None if el.get(key) is None else int(el.get(key, ""))
    except ValueError:
        raise FmuError(f"xml: variable {el.get('name')!r}: {key} {el.get(key)!r} is not an integer") from None


def _variable3(el: ET.Element, index: int, enums: dict[str, tuple[tuple[str, int], ...]]) -> ScalarVariable:
    """One FMI 3.0 variable (its element name is its type; ``<Dimension>`` children make it an array)."""
    vr = _int(el, "valueReference")
    if vr is None:
        raise FmuError(f"xml: variable {el.get('name')!r} has no integer valueReference")
    start = el.get("start")
    if el.tag == "String" and el.find("Start") is not None:
        start = " ".join(s.get("value", "") for s in el.findall("Start"))
    return ScalarVariable(
        name=el.get("name", ""), value_reference=vr, causality=el.get("causality", "local"),
        variability=el.get("variability", "continuous" if el.tag in ("Float32", "Float64") else "discrete"),
        type=el.tag, description=el.get("description", ""), start=start, unit=el.get("unit"), index=index,
        items=enums.get(el.get("declaredType", "")) if el.tag == "Enumeration" else None,
        dimensions=tuple((_int(d, "start"), _int(d, "valueReference")) for d in el.findall("Dimension")),
    )  # fmt: skip


def read(fmu: str | Path | bytes) -> ModelDescription:
    """The model description of an FMU (``.fmu`` file, extracted folder, or the XML bytes).

    Raises
    ------
    FmuError
        Unreadable FMU or malformed XML.
    """
    root = parse(fmu if isinstance(fmu, bytes) else read_xml(fmu))
    cs = root.find("CoSimulation")
    de = root.find("DefaultExperiment")
    exp: dict[str, Any] = {}
    if de is not None:
        for key in ("startTime", "stopTime", "stepSize", "tolerance"):
            if de.get(key) is not None:
                exp[key] = float(de.get(key))  # type: ignore[arg-type]
    version = root.get("fmiVersion", "")
    return ModelDescription(
        model_name=root.get("modelName", ""), guid=root.get("instantiationToken" if version.startswith("3.") else "guid", ""),
        model_identifier=None if cs is None else cs.get("modelIdentifier"), variables=_variables(root),
        default_experiment=exp, fmi_version=version,
    )  # fmt: skip
