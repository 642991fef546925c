# Runtime defaults every experiment inherits (docs/training.md).
seed = 0
log_config = dict(interval=10)                         # a log line / metrics.jsonl record every N iterations
checkpoint_config = dict(interval=1, iter_interval=0)  # epoch_N.pth every N epochs; latest.pth every M iterations (0: off)
evaluation = dict(interval=1)                          # val every N epochs; metrics and save_best come from the dataset base
find_unused_parameters = False                         # DDP: set True when a head can leave parameters unused
work_dir = None                                        # None: work_dirs/<config name>
