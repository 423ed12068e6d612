"""What the trainer, the surrogate, MACBF and the benchmarks share and the service does not use:
standard library only, importing none of the project's packages.

* :mod:`common.cli`: a command line derived from a dataclass;
* :mod:`common.files`: files that a crash leaves whole.
"""
