"""Entry point of the ensemble batch job (forcechains.batch.ensemble, docs/cluster.md):

    mpiexec -n R python mpi_jobs/ensemble.py SPEC.toml --out run.h5
"""
import sys

from forcechains.batch.ensemble import main

if __name__ == "__main__":
    sys.exit(main())
