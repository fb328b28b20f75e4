#!/bin/bash
# PBS job script for pygadget2 -- the GADGET-2 form, unchanged: two MPI ranks on one node.
# Submit from the repository root after `make` (which writes ./Gadget2) and after making the
# example ICs (`python tools/make_example_ics.py`):
#     qsub parameterfiles/job_pbs.sh
# Continue from restart files with RestartFlag 1 in the mpirun line, as with GADGET-2.
#PBS -N pygadget2-collision
#PBS -l nodes=1:ppn=2
#PBS -l walltime=01:00:00
#PBS -j oe

cd "${PBS_O_WORKDIR:-.}"
export NUMBA_NUM_THREADS=1   # one thread per rank: the ranks use the cores
mpirun -np 2 ./Gadget2 "${PARAMFILE:-parameterfiles/collision.param}"
