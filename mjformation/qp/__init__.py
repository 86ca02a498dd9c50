"""Quadratic programs: the OSQP wrapper, the exact active-set kernel, the dense dual
solver, the Riccati equation and the braking law that every QP controller falls back to."""
