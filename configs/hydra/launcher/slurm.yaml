# SLURM multirun (hydra-submitit-launcher): python scripts/train.py -m hydra/launcher=slurm
# hydra.launcher.partition=... seed=0,1,2. Extends the plugin's own schema (submitit_slurm), as the Hydra docs
# ask of a local config, rather than shadowing it.
defaults:
  - submitit_slurm
  - _self_
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
timeout_min: 30
cpus_per_task: 1
tasks_per_node: 1
mem_gb: 4
nodes: 1
signal_delay_s: 120
