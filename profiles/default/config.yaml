# Workflow profile Snakemake applies to every run of this Snakefile (`snakemake --cores 2`
# included; docs/workflow.md). A study killed on a shared machine (SIGKILL, power loss) leaves
# a stale lock and incomplete outputs behind; with these two settings the README command run
# again simply finishes the study: completed runs are kept, incomplete ones are redone (each
# stage resumes from its checkpoint), and the merge only sees complete outputs.
# The price of `nolock`: do not start two studies in the same checkout at once.
rerun-incomplete: true
nolock: true
