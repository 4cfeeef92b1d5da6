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
