"""The README's main job: synthetic data -> train -> test -> leaderboard + PNGs (see docs)."""
import sys

sys.exit('make demo: not built yet. The demo needs the synthetic world (issue: data), the model '
         '(issue: model), the evaluators and the training engine (issue: engine); until those '
         'land, `make test` is the command that works.')
