"""The planner hands freed heap memory back to the system after each step (issue 18, peak memory)."""

import sys

import numpy as np
import psutil
import pytest

from semplan_dag.planner import release_free_heap


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="malloc_trim is glibc's")
def test_release_free_heap_returns_the_holes_of_freed_arrays():
    me = psutil.Process()
    # 64 KB arrays come from the heap (below glibc's mmap threshold); freeing every other one leaves
    # ~64 MB of holes that free() alone keeps resident.
    blocks = [np.ones(8000) for _ in range(2000)]
    del blocks[::2]
    before = me.memory_info().rss
    release_free_heap()
    assert before - me.memory_info().rss > 32 * 2 ** 20
    assert len(blocks) == 1000


def test_outputs_are_not_captured_while_planning():
    """Inside `_outputs_not_captured`, execute_in_process does not keep step outputs in memory (a plan's
    IO manager has stored them); outside it, capturing is as Dagster's."""
    import dagster as dg

    from semplan_dag.planner import _outputs_not_captured

    @dg.op
    def big() -> int:
        return 42

    @dg.job
    def one():
        big()

    with _outputs_not_captured():
        result = one.execute_in_process()
    assert result.success
    with pytest.raises(Exception):
        result.output_for_node("big")
    assert one.execute_in_process().output_for_node("big") == 42
