"""Shared pieces of the asset definitions: the site partitions, the asset decorator, data versions."""

from __future__ import annotations

import hashlib
import importlib.util
from pathlib import Path
from collections.abc import Sequence

import dagster as dg

from semplan_dag.artifacts import content_version

site_partitions = dg.DynamicPartitionsDefinition(name="site")

IO_MANAGER_KEY = "semplan_io"


def param_key(name: str) -> dg.AssetKey:
    """Key of a parameter source asset: a site.toml section, or `viewpoints_<class>`."""
    return dg.AssetKey(f"{name}_params")


def ops_code_version(*modules: str) -> str:
    """Code version = hash of the semplan_ops modules an asset runs, so editing them marks it stale."""
    h = hashlib.sha256()
    for module in ("core.params", *modules):
        spec = importlib.util.find_spec(f"semplan_ops.{module}")
        # a package (e.g. targets.polyfit) is all of its modules
        files = sorted(Path(spec.origin).parent.glob("*.py")) if spec.submodule_search_locations else [spec.origin]
        for name in files:
            with open(name, "rb") as fh:
                h.update(fh.read())
    return h.hexdigest()[:12]


def site_asset(*, group: str, params: Sequence[str] = (), ops: Sequence[str] = (), deps=(),
               automation: dg.AutomationCondition | None = None, **kwargs):
    """Decorator for a per-site asset: site partitions, eager automation (or `automation`), Parquet/Zarr
    IO manager, parameter-source dependencies and a code version derived from the ops it calls. Every
    asset gets kinds shown in the UI (`asset_kinds`: its stage and its storage) and needs a description
    (the `description` argument or the function's docstring)."""

    def decorate(fn):
        description = kwargs.pop("description", None) or (fn.__doc__ or "").strip()
        if not description:
            raise TypeError(f"asset {fn.__name__} has no description: pass description= or write a docstring")
        return dg.asset(
            description=description,
            kinds=asset_kinds(group, fn),
            partitions_def=site_partitions,
            deps=[*(param_key(p) for p in params), *deps],
            automation_condition=automation or dg.AutomationCondition.eager(),
            code_version=ops_code_version(*ops),
            group_name=group,
            io_manager_key=IO_MANAGER_KEY,
            **kwargs,
        )(fn)

    return decorate


#: Dagster UI kind of each stored value type (the IO manager's format).
_STORAGE_KINDS = {"DataFrame": ("pandas", "parquet"), "ArrayBundle": ("numpy", "zarr"), "FileBundle": ("file",),
                  "dict": ("json",)}


def asset_kinds(group: str, fn) -> set[str]:
    """Kinds of an asset for the UI: "semplan", its stage (group) and its storage, read from the return
    annotation `dg.Output[<type>]`."""
    ret = str(fn.__annotations__.get("return", ""))
    storage = next((k for name, k in _STORAGE_KINDS.items() if name in ret), ())
    return {"semplan", group, *storage}


def kind_tags(*kinds: str) -> dict[str, str]:
    """Kinds as tags, for the source-asset decorators that take no `kinds` argument."""
    return {f"dagster/kind/{k}": "" for k in ("semplan", *kinds)}


def versioned(value, **metadata) -> dg.Output:
    """Wrap an asset value with a data version hashed from its content, plus metadata."""
    return dg.Output(value, data_version=dg.DataVersion(content_version(value)), metadata=metadata)


def table_preview(df, n: int = 5) -> dg.MetadataValue:
    return dg.MetadataValue.md(df.head(n).to_markdown(index=False) if len(df) else "(empty)")
