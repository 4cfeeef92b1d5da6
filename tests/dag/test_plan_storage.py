"""The plan process's storage tuning (`deploy.tune_plan_process_storage`): the same events stored and
read, in this process and by another, with a bounded number of open databases, across fork."""

from __future__ import annotations

import os
import subprocess
import sys

import dagster as dg

from semplan_dag import deploy


@dg.asset(partitions_def=dg.StaticPartitionsDefinition(["a", "b"]))
def counted() -> int:
    return 1


def _materializations(home: str) -> int:
    """Materializations of `counted` as a fresh process with Dagster's own storage code reads them."""
    code = ("import dagster as dg, sys; i = dg.DagsterInstance.from_ref(dg._core.instance.InstanceRef.from_dir(sys.argv[1]));"
            "print(len(i.fetch_materializations(dg.AssetKey('counted'), limit=100).records))")
    return int(subprocess.run([sys.executable, "-c", code, home], capture_output=True, text=True, check=True).stdout)


def test_tuned_storage_stores_every_event_and_keeps_few_databases_open(tmp_path):
    deploy.tune_plan_process_storage()
    deploy.tune_plan_process_storage()  # a second call changes nothing
    home = str(tmp_path / "home")
    os.makedirs(home)
    with dg.DagsterInstance.from_ref(dg._core.instance.InstanceRef.from_dir(home)) as instance:
        runs = 2 * deploy._MAX_OPEN + 3  # more run databases than are kept open
        for n in range(runs):
            assert dg.materialize([counted], instance=instance, partition_key="ab"[n % 2]).success
        assert len(instance.fetch_materializations(dg.AssetKey("counted"), limit=100).records) == runs
        assert 0 < len(deploy._ENGINES) <= deploy._MAX_OPEN
        assert _materializations(home) == runs

        # a forked child opens its own connections and leaves the parent's alone
        pid = os.fork()
        if pid == 0:
            ok = dg.materialize([counted], instance=instance, partition_key="a").success
            os._exit(0 if ok and os.getpid() == deploy._ENGINES_PID[0] else 1)
        _, status = os.waitpid(pid, 0)
        assert os.waitstatus_to_exitcode(status) == 0
        assert dg.materialize([counted], instance=instance, partition_key="b").success
        assert len(instance.fetch_materializations(dg.AssetKey("counted"), limit=100).records) == runs + 2
        assert _materializations(home) == runs + 2
