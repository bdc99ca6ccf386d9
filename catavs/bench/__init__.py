"""Benchmarks behind ``catavs bench ...``: figures to print, never asserted.

control (``bench control``: one control step, the batched study), tracker (``bench tracker``),
loop (``bench loop`` and ``bench record``), view (``bench loop --view``), shm (``bench shm``),
faults (``bench faults``, network namespaces); stats: the one statistics helper they all use.
"""
