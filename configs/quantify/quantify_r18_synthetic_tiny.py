# The CPU demo: the demo-size model (configs/_base_/models/quantify_r18_tiny.py) on the synthetic world
# with 224 x 128 images (configs/_base_/datasets/synthetic_tiny.py) and the demo's short schedule.
_base_ = ['../_base_/models/quantify_r18_tiny.py', '../_base_/datasets/synthetic_tiny.py',
          '../_base_/schedules/cpu_demo.py', '../_base_/default_runtime.py']
# 6 epochs (720 iterations): what fits 20 minutes on a 2-core AVX2 host (docs/benchmarks_engine.md)
runner = dict(max_epochs=6)
