"""Site styles of the synthetic generator: each module's `layout(rng, params, half, variety)` places the
buildings, water, roads, cars and trees of one kind of site (a `mesh.Layout`)."""

from __future__ import annotations

from semplan_ops.core.params import SYNTH_STYLES
from semplan_ops.synthetic.styles import campus, courtyard, harbour, riverside, street, suburb

#: Style name -> its layout function.
STYLES = {
    "suburb": suburb.layout,
    "courtyard": courtyard.layout,
    "street": street.layout,
    "campus": campus.layout,
    "riverside": riverside.layout,
    "harbour": harbour.layout,
}
assert tuple(STYLES) == SYNTH_STYLES, "styles and SynthParams' style choices must list the same names"
