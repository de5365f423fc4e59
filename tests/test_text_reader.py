"""The one tokenizer of the model and settings texts (native/include/riapc/text_reader.hpp, issue 18):
the Python module's readers refuse what the native FMUs' resource readers refuse, naming the line."""

from __future__ import annotations

import pytest

from riapc.control import native
from riapc.control.settings import ControllerSettings
from riapc.model import robots

_native = pytest.importorskip("riapc._native")


def _core(model_text: str, settings_text: str) -> None:
    _native.Core(model_text, "lq", settings_text, None, None, None, 0.0)


def _mass(text: str, mass: str) -> str:
    lines = text.splitlines(True)
    k = [i for i, line in enumerate(lines) if line.startswith("inertia ")][1]
    lines[k] = " ".join(["inertia", mass] + lines[k].split()[2:]) + "\n"
    return "".join(lines)


@pytest.fixture(scope="module")
def texts() -> tuple[str, str]:
    return native.model_text(robots.load("puma560")), native.settings_text(ControllerSettings())


@pytest.mark.parametrize("mass, needle", [("nan", "mass: 'nan' is not a finite number"), ("inf", "mass: 'inf' is not a finite number"),
                                          ("-2.0", "mass: -2 must be >= 0"), ("0x1p3", "mass: '0x1p3' is not a finite number"),
                                          ("1e999", "mass: '1e999' is not a finite number"), ("17.4kg", "'17.4kg'")])  # fmt: skip
def test_model_numbers_are_finite_and_whole(texts, mass: str, needle: str) -> None:
    model, settings = texts
    with pytest.raises(_native.ModelFormatError, match=r"model file, line \d+: ") as info:
        _core(_mass(model, mass), settings)
    assert needle in str(info.value)


def test_model_counts_are_bounded_by_the_file(texts) -> None:
    model, settings = texts
    with pytest.raises(_native.ModelFormatError, match="joints 9999: the rest of the file"):
        _core(model.replace("\njoints 6\n", "\njoints 9999\n", 1), settings)


@pytest.mark.parametrize("old, new, needle", [("\nepsilon 1.0\n", "\nepsilon nan\n", "epsilon: 'nan' is not a finite number"),
                                              ("\nhorizon 10\n", "\nhorizon 10 11\n", "horizon: expected one integer"),
                                              ("\nhorizon 10\n", "\nhorizon 1.5\n", "horizon: '1.5' is not an integer")])  # fmt: skip
def test_settings_tokens_name_the_line(texts, old: str, new: str, needle: str) -> None:
    model, settings = texts
    assert old in settings
    with pytest.raises(_native.SettingsFormatError, match=r"settings, line \d+: ") as info:
        _core(model, settings.replace(old, new, 1))
    assert needle in str(info.value)
