"""Dagster wiring of semplan: assets, IO manager, sensors, CLI."""

import warnings

import dagster as _dg

# Data versions on Output and observable sources are beta APIs we rely on deliberately.
warnings.filterwarnings("ignore", category=_dg.BetaWarning)
warnings.filterwarnings("ignore", category=_dg.PreviewWarning)
