"""The chunkers: one module each, registered with ``@CHUNKERS.register`` (:mod:`traceforge.registry`).

A chunker module stays light at import (numpy, cv2 and :mod:`traceforge.types` are imported inside
its methods): the API process lists the chunkers to validate a job's ``chunk.method``.
"""
