"""Closures of the thesis (drag, packing, kinetic theory, k–ε, scales), written once for NumPy and UFL."""
