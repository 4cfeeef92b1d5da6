"""Domain randomisation of the synthetic generator (`SynthParams.randomise`): what a classifier must not
rely on varies from tile to tile, reproducibly by seed. Draws come from their own generator
(`numpy.random.default_rng([seed, 0x5EED])`), so the layout's own draws are those of the plain site."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from semplan_ops.core.params import SynthParams
from semplan_ops.synthetic.colour import DEFAULT_PALETTE, Palette, random_palette
from semplan_ops.synthetic.vegetation import TREE_SHAPES
from semplan_ops.synthetic.water import WATER_COLORS

_STREAM = 0x5EED


@dataclass
class Variety:
    """The looks of one site: palette, crown shapes, and a generator for water colours (None = the
    styles' own colours)."""

    palette: Palette
    tree_shapes: tuple[str, ...]
    aux: np.random.Generator | None = None

    def water_colour(self, default: str) -> str:
        """A WATER_COLORS name: `default`, or a random one when randomising."""
        if self.aux is None:
            return default
        names = list(WATER_COLORS)
        return names[int(self.aux.integers(len(names)))]


def variety(seed: int, params: SynthParams) -> tuple[SynthParams, Variety]:
    """(params to build with, looks). Without `params.randomise`: params unchanged, the default palette
    and dome crowns. With it: mesh resolution 0.5-2 m edges (log-uniform), vertex noise 0-8 cm (at most 10 % of
    the edge), colour
    noise 0.02-0.08, terrain range 0.5-8 m (the riverside rise 10-30 m), a random palette (roofs, facades,
    ground materials, sun, wall shading, shadows, texture) and a random mix of crown shapes."""
    if not params.randomise:
        return params, Variety(DEFAULT_PALETTE, ("dome",))
    aux = np.random.default_rng([int(seed), _STREAM])
    edge = float(np.exp(aux.uniform(np.log(0.5), np.log(2.0))))
    drawn = replace(
        params,
        edge_m=edge,
        noise_m=float(aux.uniform(0.0, min(0.08, 0.1 * edge))),
        color_noise=float(aux.uniform(0.02, 0.08)),
        terrain_amplitude_m=float(aux.uniform(0.5, 8.0)),
        terrain_rise_m=float(aux.uniform(10.0, 30.0)),
    )
    k = int(aux.integers(1, len(TREE_SHAPES) + 1))
    shapes = tuple(aux.choice(TREE_SHAPES, size=k, replace=False).tolist())
    return drawn, Variety(random_palette(aux), shapes, aux)
