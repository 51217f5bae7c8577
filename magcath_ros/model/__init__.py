"""The quasi-static 3D deflection model (Liu et al., IEEE TBME): numpy, scipy and numba, no ROS.

Units are SI (m, kg, s, N, Pa, A, T); vectors are in the base frame (the clamp)
unless a name says otherwise.

>>> from magcath_ros.model import load_catheter, DeflectionModel
>>> model = DeflectionModel(load_catheter("msg_config/prototype.yaml"), segments=27)
>>> sol = model.solve(currents={"distal_axial": 0.2}, field=(-3.0, 0.0, 0.0))
"""

# Before any kernel is defined: the cache key of every kernel, and the notice while they compile.
from magcath_ros.model import compile_notice, kernel_cache  # noqa: F401
from magcath_ros.model.catheter import Catheter, Coil, CoilSet, Tube, catheter_from_dict, load_catheter
from magcath_ros.model.equilibrium import SCHEMES
from magcath_ros.model.inverse import InverseResult, InverseSolver
from magcath_ros.model.solver import DeflectionModel, Solution

__all__ = [
    "SCHEMES",
    "Catheter",
    "Coil",
    "CoilSet",
    "DeflectionModel",
    "InverseResult",
    "InverseSolver",
    "Solution",
    "Tube",
    "catheter_from_dict",
    "load_catheter",
]
