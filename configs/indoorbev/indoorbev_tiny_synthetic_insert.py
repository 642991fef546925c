# The tiny IndoorBEV config with ObjectInsert (GT sampling, issue 26): objects of other training rooms pasted
# into each scan before the augmentations. Build the database first (training split only):
#   python tools/create_data.py gt_database --root data/indoor --split mini_train
# An option, not the default: no side-by-side training run has shown it helps or does no harm (docs/indoorbev.md).
from bevstack.config import ref

_base_ = ['./indoorbev_tiny_synthetic.py']

# movable classes only, K per class (ours)
train_pipeline = ref('_base_.train_pipeline').insert(
    dict(type='ObjectInsert', classes=ref('class_names'), sample_groups=dict(table=1, chair=2, person=1, robot=1, misc=2),
         db_path='v1.0-mini/indoor_gt_database_mini_train.npz', min_points=5, margin=0.05, prob=1.0),
    after='LoadFootprints')
