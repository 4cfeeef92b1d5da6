"""Dagster wiring of semplan: assets, IO manager, sensors, CLI.

Importing the package imports nothing else: `semplan plan` finds a warm worker (`semplan_dag.worker`)
before it imports Dagster."""
