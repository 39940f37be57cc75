"""The ground floor: pure numpy algorithms (no pybullet, no py_trees).

Importing it first pins numpy's and OpenBLAS's CPU kernels so that every x86-64 machine
computes the same bits (``primitives.determinism``); bt_search and backends import it
before anything that loads numpy.
"""

from primitives.determinism import pin_cpu

pin_cpu()
