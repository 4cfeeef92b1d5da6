"""Observable source assets: the site mesh file and one parameter source per site.toml section.

Each observation returns the data version of every site partition: the mesh's file hash, and for
parameters the hash of the section's effective values (see `semplan_dag.sites.param_versions`).
"""


import dagster as dg

from semplan_dag.defs.common import kind_tags, site_partitions
from semplan_dag.sites import SiteStore, mesh_version, param_source_names, param_versions


@dg.observable_source_asset(partitions_def=site_partitions, group_name="inputs", tags=kind_tags("inputs", "mesh"),
                            description="The site's proxy mesh file (data version = hash of its bytes and of the texture "
                                        "files it refers to).")
def site_mesh(context, sites: SiteStore) -> dg.DataVersionsByPartition:
    return dg.DataVersionsByPartition({name: mesh_version(s.mesh) for name, s in sites.sites(context.instance).items()})


def _param_source(name: str) -> dg.SourceAsset:
    @dg.observable_source_asset(name=name, partitions_def=site_partitions, group_name="inputs",
                                tags=kind_tags("inputs", "toml"),
                                description=f"Parameters `{name}` of each site's site.toml (hash of the values).")
    def _observe(context, sites: SiteStore) -> dg.DataVersionsByPartition:
        return dg.DataVersionsByPartition(
            {site: param_versions(s.params_file)[name] for site, s in sites.sites(context.instance).items()})

    return _observe


param_sources = [_param_source(name) for name in param_source_names()]
