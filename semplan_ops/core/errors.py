"""The one error family of semplan, raised everywhere and caught once at the boundary (CLI, assets).

Each subclass is a distinction a caller acts on:

- `InputError`: the data handed in is unusable (mesh file, site folder, arrays of the wrong shape,
  a model file, an output folder); the user fixes the input.
- `ParameterError`: a parameter value is out of range or of the wrong type (site.toml, a CRS, a
  geo-reference); the user fixes the parameter.
- `InfeasiblePlanError`: inputs and parameters are valid, but no safe plan or mission can be made
  from them (no home point, a leg that cannot be flown, a battery that cannot reach a view).

All derive from `ValueError` as well, so callers that treat bad values generically still catch them.
"""

from __future__ import annotations


class SemplanError(ValueError):
    """Base of every error semplan raises on purpose; the message says what, where and what to do."""


class InputError(SemplanError):
    """Input data (mesh, site folder, arrays, model file, output folder) cannot be used."""


class ParameterError(SemplanError):
    """A parameter is wrong; the message names section, key, value and the allowed range."""


class InfeasiblePlanError(SemplanError):
    """Valid inputs, but no safe plan or mission can be made from them; the message says why."""


class BuildingWarning(UserWarning):
    """A building's model was replaced by a fallback or could not be built; the message names it."""
