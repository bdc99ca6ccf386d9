"""Benchmarks behind ``catavs bench ...``: figures to print, never asserted.

control (``bench control``/study), tracker (``bench tracker``), loop (``bench loop``/``record``),
view (``bench loop --view``), faults (``bench faults``, network namespaces).
"""
