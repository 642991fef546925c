# The seed's setting (shared/seeds/002): SegFormer-B3, 3 classes, 640 x 480 on the off-road world,
# NVlabs' schedule (AdamW lr 6e-5, wd 0.01, head lr x10, poly, 1500 warm-up iterations).
_base_ = ['../_base_/models/segformer_mit_b3.py', '../_base_/datasets/offroad_seg.py',
          '../_base_/schedules/segformer_poly_160k.py', '../_base_/default_runtime.py']
