"""keep_freed_memory: a freed 24 MB activation-sized buffer is reused, not page-faulted in again."""
import subprocess
import sys
import textwrap

import pytest

# keep_freed_memory first, in a fresh process (as the engine applies it at start-up): a glibc default phase
# before it leaves the heap in a state that depends on glibc's dynamic mmap threshold (the old test was flaky)
SCRIPT = textwrap.dedent("""
    import resource, torch
    from bevstack.engine.host_memory import keep_freed_memory
    applied = keep_freed_memory()
    torch.empty(6 * 1024 * 1024).fill_(1.0)  # 24 MB, below glibc's 32 MB cap; freed at once
    faults = []
    for _ in range(10):
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        torch.empty(6 * 1024 * 1024).fill_(1.0)
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
    print(applied, sum(faults[5:]))
""")


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='mallopt is a glibc (Linux) call')
def test_freed_buffers_are_kept_instead_of_refaulted():
    out = subprocess.run([sys.executable, '-c', SCRIPT], capture_output=True, text=True, check=True).stdout
    applied, kept = out.split()
    assert applied == 'True'
    # kept, the heap reuses the freed pages: in the steady state (the last 5 of 10 reallocations, as training
    # steps after the first few) less than one buffer (6144 pages) is faulted in, in all
    assert int(kept) < 1000, kept
