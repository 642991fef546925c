# The CPU demo: the demo-size model (configs/_base_/models/quantify_r18_tiny.py) on the synthetic world
# with 224 x 128 images (configs/_base_/datasets/synthetic_tiny.py) and the demo's short schedule.
_base_ = ['../_base_/models/quantify_r18_tiny.py', '../_base_/datasets/synthetic_tiny.py',
          '../_base_/schedules/cpu_demo.py', '../_base_/default_runtime.py']
