"""``python -m statemerge`` and the ``pipeline`` console script.

Numeric libraries are pinned to one thread *before* numpy is imported: a BLAS
reduction split over a different number of threads can round differently, and the
same parameters must give byte-identical artifacts whether a stage runs in this
process (``-j 1``) or in a worker of the pool (which uses one thread per worker,
since the workers already fill the cores). Set the variables yourself to override.
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


def main() -> None:
    from statemerge.pipeline.cli import main as cli_main

    cli_main()


if __name__ == "__main__":
    main()
