"""catplan's planning core: problems, CAT-MTL formulas, reference semantics and solver encodings.

This package knows nothing of the web or of databases; it takes plain values and returns plain values.
"""
