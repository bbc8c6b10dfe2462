"""Memory figures that tell a leak from paged-in code and from free heap the allocator keeps."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from drake_lfd.errors import DrakeLfdError
from drake_lfd.memory import MMAP_THRESHOLD, bound_heap_growth, memory

linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc/self/status is Linux's")
glibc = pytest.mark.skipif(memory().heap_in_use is None, reason="mallinfo2/mallopt are glibc's")


@linux
def test_resident_memory_is_its_anonymous_and_file_backed_parts():
    m = memory()
    assert m.rss > 0 and m.rss_anon > 0 and m.rss_file > 0
    assert m.rss_anon + m.rss_file <= m.rss + 0.01  # RssShmem is the rest
    before = memory().rss_anon
    block = np.ones(64 * 2**20 // 8)  # 64 MB, every page touched
    assert memory().rss_anon - before >= 60
    assert memory().as_dict(suffix="_mb_end")["rss_anon_mb_end"] == pytest.approx(memory().rss_anon, abs=0.02)
    del block


_TRANSIENT = textwrap.dedent(f"""
    import sys
    import numpy as np
    from drake_lfd.memory import bound_heap_growth, memory

    big = np.ones(16 * 2**20 // 8)
    del big  # a large mapped block freed: glibc raises its thresholds to its size
    if sys.argv[1] == "bounded":
        assert bound_heap_growth()
    m0 = memory()
    blocks = [np.ones({MMAP_THRESHOLD} // 8 * 3) for _ in range(16)]  # 16 x 768 kB, a cycle's transient
    mapped = memory().heap_mapped - m0.heap_mapped
    del blocks
    print(mapped, memory().rss_anon - m0.rss_anon)
""")


@linux
@glibc
@pytest.mark.parametrize("policy", ["glibc's", "bounded"])
def test_bound_heap_growth_maps_transient_blocks_that_glibc_would_keep_in_the_heap(policy):
    # In a fresh process each (the policy is process-wide).  By default, once a large mapped block was
    # freed, glibc serves smaller large blocks from the heap, which grows and keeps them when they are
    # freed; after bound_heap_growth() they are mapped on their own and given back.
    out = subprocess.run([sys.executable, "-c", _TRANSIENT, policy], capture_output=True, text=True, check=True)
    mapped, kept = map(float, out.stdout.split())
    if policy == "bounded":
        assert mapped > 11.0 and kept < 1.0  # the 12 MB were mapped, and given back
    else:
        assert mapped < 1.0 and kept > 11.0  # from the heap, and still resident after the free


@pytest.mark.parametrize("kwargs, name", [({"mmap_threshold": 0}, "mmap_threshold"),
                                          ({"trim_threshold": -5}, "trim_threshold"),
                                          ({"mmap_threshold": 2.5e5}, "mmap_threshold"),
                                          ({"trim_threshold": True}, "trim_threshold"),
                                          ({"mmap_threshold": 2**31}, "mmap_threshold")])
def test_bad_thresholds_are_refused_naming_the_argument(kwargs, name):
    with pytest.raises(DrakeLfdError, match=name):
        bound_heap_growth(**kwargs)
