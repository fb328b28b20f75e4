#!/bin/bash
# Slurm job script for pygadget2 -- the GADGET-2 form, unchanged: two MPI ranks on one node.
# Submit from the repository root after `make` (which writes ./Gadget2) and after making the
# example ICs (`python tools/make_example_ics.py`):
#     sbatch parameterfiles/job_slurm.sh
# pygadget2's MPI is the mpich wheel's: start it with that mpirun (inside the allocation); use
# `srun` only with an MPI that your Slurm's PMI supports.
#SBATCH --job-name=pygadget2-collision
#SBATCH --nodes=1
#SBATCH --ntasks=2
#SBATCH --time=01:00:00

cd "${SLURM_SUBMIT_DIR:-.}"
export NUMBA_NUM_THREADS=1   # one thread per rank: the ranks use the cores
mpirun -np "${SLURM_NTASKS:-2}" ./Gadget2 "${PARAMFILE:-parameterfiles/collision.param}"
