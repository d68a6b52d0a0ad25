# SLURM through hydra-submitit-launcher, with the settings a pgnn job needs:
#   python -m pgnn.train -m experiment=table1 hydra/launcher=slurm hydra.launcher.partition=<yours>
# One job = one training run: 1 CPU is enough (torch_threads: 1); set gpus_per_node: 1 and
# trainer.accelerator=gpu to train on GPUs. Any sbatch option: hydra.launcher.additional_parameters.
defaults:
  - submitit_slurm

partition: null          # your cluster's partition (required by most clusters)
timeout_min: 180         # wall-time limit per job; the 'all' scenario is the longest
cpus_per_task: 1
gpus_per_node: 0
mem_gb: 4                # a run peaks at about 0.6 GB
array_parallelism: 64    # jobs running at once
