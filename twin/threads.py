"""The environment of a worker process that must not start a thread pool of its own.

OpenBLAS and OpenMP start one thread per core, spinning after each call; in a sweep's workers
(already a process per CPU) or a job's planning worker (beside the run loop, which needs its
core) they would take CPU from the work that matters. Set before the process imports numpy.
"""

THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
