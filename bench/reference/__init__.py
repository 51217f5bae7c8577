"""Independent continuum reference solvers (written without reference to magcath_ros.model).

``kirchhoff``: static Kirchhoff rod, clamped at s = 0, under dead loads and magnetic couples,
solved by (multiple) shooting with load continuation.
"""

from bench.reference.kirchhoff import (
    CoilSet,
    ReferenceSolution,
    RodSpec,
    Section,
    rod_from_yaml,
    rod_with_sections_from_yaml,
    solve_reference,
)

__all__ = [
    "CoilSet",
    "ReferenceSolution",
    "RodSpec",
    "Section",
    "rod_from_yaml",
    "rod_with_sections_from_yaml",
    "solve_reference",
]
