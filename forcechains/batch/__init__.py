"""The MPI batch job: a spec's tasks farmed over ranks into one HDF5 file (docs/cluster.md).

`ensemble` is the job (the only module of the package that imports mpi4py); `writer` is the
plain process that owns the output file. Run it as `mpiexec -n R python -m
forcechains.batch.ensemble SPEC.toml --out run.h5`, or through mpi_jobs/ensemble.py of a checkout.
"""
