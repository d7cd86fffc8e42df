# Snakemake profile for a SLURM cluster (snakemake-executor-plugin-slurm; docs/workflow.md):
#   pip install -e '.[cluster]'
#   snakemake --profile profiles/slurm --config 'study={name: paper}'
# Each rule's threads, mem_mb and runtime (minutes) become the job's CPUs, memory and time
# limit. Set your account and partition here or on the command line:
#   --default-resources slurm_account=ACCOUNT slurm_partition=PARTITION
executor: slurm
jobs: 200
latency-wait: 60
retries: 1
printshellcmds: true
keep-going: true
rerun-triggers: [mtime, params, input, code]
default-resources:
  mem_mb: 2000
  runtime: 60
  # slurm_account: "ACCOUNT"
  # slurm_partition: "PARTITION"
set-resources:
  biaxial:
    runtime: 1440
  cbr:
    runtime: 1440
  prepare:
    runtime: 720
