# submitit's local executor (same interface as Slurm, runs on this machine): used by the tests.
defaults:
  - submitit_local
timeout_min: 30
cpus_per_task: 1
gpus_per_node: 0
tasks_per_node: 1
mem_gb: 4
nodes: 1
