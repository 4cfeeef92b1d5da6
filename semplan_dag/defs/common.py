"""Shared pieces of the asset definitions: the site partitions, the asset decorator, data versions."""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib.util
import re
import warnings
from collections.abc import Sequence
from pathlib import Path

import dagster as dg

from semplan_dag.artifacts import content_version
from semplan_dag.previews import preview_metadata

# data versions on Output and observable sources are beta APIs we rely on deliberately; every module that
# defines or runs an asset imports this one
warnings.filterwarnings("ignore", category=dg.BetaWarning)
warnings.filterwarnings("ignore", category=dg.PreviewWarning)

site_partitions = dg.DynamicPartitionsDefinition(name="site")

IO_MANAGER_KEY = "semplan_io"

#: Asset tag of the assets `semplan plan` may run in a second process beside the rest of their wave
#: (`planner.lane_schedule`): the safety shell (beside the segmentation), the terrain polygons (beside the
#: building models), the report's references (the baselines, the report scene: they need only the mesh, its
#: labels and the shell) and the plan's coverage (beside the route).
LANE_TAG = "semplan/lane"
SIDE_LANE = {LANE_TAG: "side"}


def param_key(name: str) -> dg.AssetKey:
    """Key of a parameter source asset: a site.toml section, or `viewpoints_<class>`."""
    return dg.AssetKey(f"{name}_params")


def _module_file(module: str) -> Path | None:
    """The source file of a semplan_ops module (a package -> its __init__.py), found on disk without
    importing anything; None when `module` is not a semplan_ops module (e.g. a function name)."""
    root = Path(importlib.util.find_spec("semplan_ops").origin).parent
    parts = module.split(".")
    if parts[0] != "semplan_ops":
        return None
    base = root.joinpath(*parts[1:])
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


#: An import statement at the start of a line, at any indentation (function-level imports included):
#: `import a.b`, `from .a import b, c`, `from a import (b,\n c)`.
_IMPORT_LINE = re.compile(r"^[ \t]*(?:from[ \t]+[.\w]+[ \t]+import[ \t]+(?:\([^)]*\)|[^\n]*)|import[ \t]+[^\n]*)",
                          re.MULTILINE)


def _import_statements(source: str) -> list[ast.stmt]:
    """The import statements of a module's source, each parsed on its own (about ten times faster than
    parsing the whole module, which every plan does for every asset's code version). A line in a
    docstring that reads as an import counts too: at worst an extra module in a code version."""
    statements = []
    for match in _IMPORT_LINE.finditer(source.replace("\\\n", " ")):
        try:
            statements += ast.parse(match.group(0).strip()).body
        except SyntaxError:
            continue
    return [s for s in statements if isinstance(s, (ast.Import, ast.ImportFrom))]


@functools.cache
def ops_imports(module: str) -> frozenset[str]:
    """The semplan_ops modules `module` imports directly, function-level imports included (from its source)."""
    path = _module_file(module)
    if path is None:
        return frozenset()
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in _import_statements(path.read_text()):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            found.add(base)
            # `from semplan_ops.core import labels` imports the submodule labels
            found |= {f"{base}.{alias.name}" for alias in node.names}
    if path.name == "__init__.py":
        # a package (e.g. targets.polyfit) is all of its modules
        found |= {f"{module}.{p.stem}" for p in path.parent.glob("*.py") if p.name != "__init__.py"}
        found |= {f"{module}.{p.parent.name}" for p in path.parent.glob("*/__init__.py")}
    return frozenset(m for m in found if _module_file(m) is not None)


def ops_closure(*modules: str) -> list[str]:
    """Sorted transitive closure of the semplan_ops modules imported by `modules` (names relative to
    semplan_ops, e.g. "segmentation.classify"), the modules themselves included."""
    seen: set[str] = set()
    frontier = [f"semplan_ops.{m}" for m in modules]
    while frontier:
        module = frontier.pop()
        if module not in seen:
            seen.add(module)
            frontier.extend(ops_imports(module) - seen)
    return sorted(seen)


def ops_code_version(*modules: str) -> str:
    """Code version = hash of the semplan_ops modules an asset runs and of everything they import,
    transitively (so editing core/labels.py marks every asset whose ops use the labels stale)."""
    h = hashlib.sha256()
    for module in ops_closure("core.params", *modules):
        h.update(module.encode())
        h.update(_module_file(module).read_bytes())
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
    """Wrap an asset value with a data version hashed from its content, plus metadata (over the UI preview
    of `previews.preview_metadata`: row count, head, per-class counts, a top-view plot)."""
    return dg.Output(value, data_version=dg.DataVersion(content_version(value)),
                     metadata={**preview_metadata(value), **metadata})


def table_preview(df, n: int = 5) -> dg.MetadataValue:
    return dg.MetadataValue.md(df.head(n).to_markdown(index=False) if len(df) else "(empty)")
