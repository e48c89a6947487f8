"""Project-wide pytest setup, loaded before any test module imports numpy.

The tests run simulated drives in threads beside the code under test on a 2-core machine:
OpenBLAS threads competing with them stall the drive's thread for a second or more (seen as
spurious TPDO and heartbeat timeouts). One BLAS thread is also faster for our tiny matrices.
``pythonpath`` in pyproject.toml puts the checkout on sys.path so ``benchmarks`` imports.
The package's own pytest plugin (``sim_drive``) is loaded here too: the entry point that an
install registers is not there in a checkout that was installed before it existed.
"""

import os

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

pytest_plugins = ["sim.pytest_plugin"]
