"""Measurement scripts (tools, not model or data code), driven by ``tools/benchmark_parts.py``.

``attention``: Quantify vs standard attention FLOPs and latency; ``temporal_stream``: streaming
latency of the temporal config against its single-frame twin; ``raycast``: the synthetic world's
camera ray casters; ``rig``: the 6-camera ring rig the model benchmarks feed.  Importing this
package imports none of them (each pulls in the parts it measures).
"""
