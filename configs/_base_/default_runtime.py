# Runtime defaults every experiment inherits (docs/training.md). Experiment configs list this file
# last in _base_, so it holds only keys that schedules and dataset bases do not set: the
# evaluation interval is `val_interval` (a schedule's), the metrics `evaluation` (a dataset's).
seed = 0
log_config = dict(interval=10)                           # a log line / metrics.jsonl record every N iterations
checkpoint_config = dict(interval=1, iter_interval=200)  # epoch_N.pth every N epochs; latest.pth every M iterations (0: off)
find_unused_parameters = False                           # DDP: set True when a head can leave parameters unused
work_dir = None                                          # None: work_dirs/<config name>
