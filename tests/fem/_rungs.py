"""Rung-5 checks shared by the FEM ladder tests (quadrilaterals and triangles)."""

from mpi4py import MPI


def min_c(sol) -> float:
    """The smallest volume fraction over all ranks."""
    return sol.comm.allreduce(float(sol.c.x.array[: sol._nq].min()), op=MPI.MIN)


def bounds_and_mass(sol, c_min=None):
    """Rung 5: mass drift < 1e-8 relative, c <= c*(1 + 1e-3), c >= −1e-8."""
    assert abs(sol.masses()[0] / sol.mass0 - 1.0) < 1e-8
    assert sol.overshoot() <= 1e-3 * sol.c_star
    assert (min_c(sol) if c_min is None else c_min) >= -1e-8


def track_min_c(sol):
    """Wrap ``sol.step`` so that the smallest c over all steps is recorded."""
    seen = {"c_min": min_c(sol)}
    step = sol.step

    def tracked():
        info = step()
        seen["c_min"] = min(seen["c_min"], min_c(sol))
        return info

    sol.step = tracked
    return seen
