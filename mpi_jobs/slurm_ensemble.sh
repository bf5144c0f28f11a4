#!/bin/bash
# SLURM example: the paper study on 64 ranks, resumable across time limits.
#   sbatch mpi_jobs/slurm_ensemble.sh                       # SPEC and OUT below, or:
#   SPEC=mpi_jobs/demo.toml OUT=demo.h5 sbatch mpi_jobs/slurm_ensemble.sh
# Resubmitting the same script continues where the last job stopped (finished tasks are kept);
# chain pieces with: sbatch --dependency=afterany:<jobid> mpi_jobs/slurm_ensemble.sh
#SBATCH --job-name=forcechains-ensemble
#SBATCH --ntasks=64
#SBATCH --cpus-per-task=1
#SBATCH --mem-per-cpu=2G
#SBATCH --time=02:00:00
#SBATCH --output=ensemble-%j.log
# SIGTERM 120 s before the time limit reaches the ranks (slurm then waits KillWait before
# SIGKILL): rank 0 stops handing out tasks, lets the writer commit, prints the summary.
#SBATCH --signal=TERM@120

set -euo pipefail
SPEC=${SPEC:-mpi_jobs/paper.toml}
OUT=${OUT:-paper.h5}

# module load python/3.11 mpich          # site specific: an MPI matching mpi4py's
# source ~/venvs/forcechains/bin/activate

# One core per rank: no hidden threads in numpy or numba.
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 NUMBA_NUM_THREADS=1
# numba writes its cache next to the installed package; if that is read-only, point it at a
# shared directory every node can read and write:
# export NUMBA_CACHE_DIR=$HOME/.cache/forcechains-numba

# Compile the numba kernels once, here, before 64 ranks race on the cache.
python -m forcechains.warmup "$SPEC"

# srun starts the ranks (PMI); with a self-built MPICH use: mpiexec -n "$SLURM_NTASKS" python ...
srun python mpi_jobs/ensemble.py "$SPEC" --out "$OUT" --no-warmup --progress-interval 60
