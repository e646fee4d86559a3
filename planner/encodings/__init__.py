"""Solver encodings of the CAT-MTL problem: ``cpsat`` (fast, default) and ``paper`` (the paper's MIP)."""
