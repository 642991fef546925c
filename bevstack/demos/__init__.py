"""End-to-end demos run by ``tools/demo.py --task NAME`` (the driving demo lives in tools/demo.py)."""
