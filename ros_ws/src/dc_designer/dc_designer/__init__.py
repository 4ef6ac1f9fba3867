"""
dc_designer package.

Importing it sets ``OPENBLAS_NUM_THREADS=1`` (and ``OMP_NUM_THREADS``) unless the user set
them: the designer's matrices are small (tens of columns), and on a machine whose cores the
control loop also uses, OpenBLAS threads that spin for a core made a 1600 x 20 least-squares
solve 400 times slower (0.26 ms alone, 109 ms under a load of 2.9 on 2 cores;
``docs/results/speed.md``). It must run before numpy loads, so it is here, where every
entry point of the package starts; the solver's child process inherits it.
"""

import os

for _name in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS'):
    os.environ.setdefault(_name, '1')
