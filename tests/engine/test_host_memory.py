"""keep_freed_memory: a freed 24 MB activation-sized buffer is reused, not page-faulted in again."""
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import resource, sys, torch
    from bevstack.engine.host_memory import keep_freed_memory
    def faults_of_reallocating():
        torch.empty(6 * 1024 * 1024).fill_(1.0)  # 24 MB, below glibc's 32 MB cap; freed at once
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        for _ in range(10):
            torch.empty(6 * 1024 * 1024).fill_(1.0)
        return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
    default = faults_of_reallocating()
    applied = keep_freed_memory()
    kept = faults_of_reallocating()
    print(applied, default, kept)
""")


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='mallopt is a glibc (Linux) call')
def test_freed_buffers_are_kept_instead_of_refaulted():
    out = subprocess.run([sys.executable, '-c', SCRIPT], capture_output=True, text=True, check=True).stdout
    applied, default, kept = out.split()
    assert applied == 'True'
    # kept, the heap reuses the freed pages: no fresh faults. (The default depends on glibc's dynamic mmap
    # threshold, which a first free may already have raised, so it is printed, not asserted.)
    assert int(kept) < 1000, (default, kept)
