# The two seed-000 heads on the Quantify encoder's BEV (MultiTaskBEVDetector): 100 x 100 cells over
# 20 x 20 m, so the labels are made at 0.2 m:
#   python tools/create_bev_labels.py --dataroot data/robot --version v1.0-mini --res 0.2 --out data/robot/bev_labels_0.2
_base_ = ['../_base_/models/quantify_r18_tiny.py', '../_base_/datasets/robot.py',
          '../_base_/schedules/cpu_demo.py', '../_base_/default_runtime.py']

pc_range = (-10.0, -10.0, -0.5, 10.0, 10.0, 2.5)
label_dir = 'bev_labels_0.2'
model = dict(
    bev_encoder=dict(num_cams=4, num_points_in_pillar=4),
    heads=dict(_delete_=True,
               sem=dict(type='SemanticBEVHead', in_channels=64, num_classes=5, mid_channels=32),
               elev=dict(type='ElevationBinHead', in_channels=64, mid_channels=32,
                         z_range=(-3.1, 3.1), n_bins=31)),  # bins centred on the floor (pointbev_semelev_r50.py)
    task_weights=dict(_delete_=True, sem=1.0, elev=1.0),
)
