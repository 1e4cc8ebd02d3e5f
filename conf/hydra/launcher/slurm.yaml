# Slurm cluster sweeps with hydra-submitit-launcher: python scripts/learn.py -m hydra/launcher=slurm control=25hz,50hz,75hz,100hz
# Set partition/account for your cluster on the command line: hydra.launcher.partition=gpu
defaults:
  - submitit_slurm
timeout_min: 60
gpus_per_node: 1
tasks_per_node: 1
cpus_per_task: 8
mem_gb: 32
nodes: 1
