"""fcopt: optimal control-voltage profiles for the PTB Flow Comparator piston prover."""

import os as _os

# casadi's IPOPT plugin brings its own OpenBLAS and the OpenMP runtime of MUMPS; both start one
# busy-waiting thread per core. On these KKT systems the extra threads gain no wall time, and
# beside the studies engine's workers (one per core) they spin against each other: a continued
# envelope point took 14.1 s CPU with them and 9.9 s without, in the same wall time. Both read
# the variables when the plugin loads (at the first solve), so this holds whatever was imported
# first; set them before starting Python to give the solver more threads.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
