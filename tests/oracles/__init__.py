"""Independent numpy references of the package's compiled kernels (test oracles).

Each module holds the plain formulas a stage's kernel is compared with in the
tests; the package itself never calls them.
"""
