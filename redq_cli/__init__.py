"""redq-cli: REDQ, SAC, DroQ and CrossQ for Gymnasium Box2D tasks, with exact resume and paper-ready
outputs.

The folders are layers; a module imports only its own layer or a lower one (tests/test_layers.py):

    errors.py, formatting.py, returns.py,  no project imports
    checks.py
    algo/ (algo/kernels/)                  configs, envs, networks, the agents' updates
    runs/                                  a run folder's files: paths, records, checkpoints, lock
    train/                                 the training loop, its sessions, rollouts and videos
    analysis/                              eval, render, watch, ls, plots and summaries of runs
    sweep/                                 grids of runs, their plan and backends
    api.py, cli/                           the Python API and the command line (cli may use api)
"""

__version__ = "0.1.0"
