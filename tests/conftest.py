"""Suite-wide settings.

The numerics do many small factorisations; OpenBLAS's default of one thread per
detected core makes them many times slower on a shared 2-core machine (the same
reason ``ident.cli`` pins one thread). Set before any test module imports numpy;
a value the user exported wins.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
