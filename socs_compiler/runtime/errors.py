"""The errors of the runtime: a spec that does not load, a build that fails, an unknown name, a status."""

from __future__ import annotations

from typing import TYPE_CHECKING, Mapping

import numpy as np

from ..diagnostics import did_you_mean

if TYPE_CHECKING:                   # annotations only: api imports this module
    from .api import CompiledModel
    from .result import SimulationResult


class LoadError(Exception):
    """A spec that cannot be compiled: ``diagnostics`` holds every message."""

    def __init__(self, message: str, diagnostics=()):
        super().__init__(message)
        self.diagnostics = tuple(diagnostics)


class BuildError(Exception):
    """The C compiler is missing or failed on the generated code."""


class ExtensionWarning(RuntimeWarning):
    """The Python extension of a model could not be built: its C is called through ctypes."""


class UnknownNameError(KeyError, ValueError):
    """A parameter, coordinate or velocity name the model does not have (message with did-you-mean)."""

    def __str__(self):
        return str(self.args[0]) if self.args else ""


class ModelError(ValueError):
    """A generated function returned a nonzero status (state or parameters outside the domain...)."""

    def __init__(self, model: str, function: str, status, status_names: Mapping[int, str]):
        self.function = function
        self.status = status
        codes = sorted(set(int(s) for s in np.ravel(status)) - {0})
        super().__init__(f"{model}.{function}: "
                         + ", ".join(status_names.get(c, str(c)) for c in codes))


def unknown_name_message(name: str, kind: str, model: CompiledModel) -> str:
    """"unknown parameter 'Tc'; did you mean 'T_c'?" and a hint when it is another kind of name."""
    pools = {"parameter": model.parameter_names,
             "coordinate or velocity": model.coordinate_names + model.velocity_names}
    msg = f"{model.name} has no {kind} '{name}'{did_you_mean(name, pools[kind])}"
    for other, pool in pools.items():
        if other != kind and name in pool:
            hint = "--set / params" if other == "parameter" else "--init / init"
            msg += f" ('{name}' is a {other}: give it with {hint})"
    if not did_you_mean(name, pools[kind]):
        known = ", ".join(pools[kind]) or "none"
        msg += f"; the {kind}s are: {known}"
    return msg


class SimulationError(Exception):
    """A simulation that cannot be run or finished; the message says why."""

    def __init__(self, message: str, result: "SimulationResult | None" = None):
        super().__init__(message)
        self.result = result


class InitError(SimulationError):
    """Initial values that do not determine a state, or that no state matches."""
