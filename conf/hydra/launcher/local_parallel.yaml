# Local parallel sweeps with hydra-joblib-launcher: python scripts/learn.py -m hydra/launcher=local_parallel control=25hz,50hz
defaults:
  - joblib
n_jobs: 2
backend: loky
prefer: processes
