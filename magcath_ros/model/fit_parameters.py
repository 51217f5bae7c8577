"""What a fit estimates: the parameter groups, and a parameter vector as catheters.

A fit (:mod:`magcath_ros.model.calibration`) chooses among four groups:

* ``modulus``: the tube's Young's modulus E, one for all sessions, bounded to the
  maker's 1-50 MPa (Section V-B).
* ``forces``: per session, the paper's virtual tip force (dead load, base frame) along
  ``force_axes`` (default ``"x"``, the in-plane lateral direction).
* ``sections``: the coil sections' stiffness factor, one shared by all sections
  (``sections="shared"``, the default) or one per section (``"per-set"``). Only for a
  catheter whose coil sets have a length (:class:`~magcath_ros.model.catheter.CoilSet`).
* ``rest-curvature``: per session, the unloaded catheter's curvature component(s)
  ``curvature_axes`` (default ``"y"``: bending in the x-z image plane), uniform
  (``rest_pieces=1``) or constant on each of ``rest_pieces`` equal pieces of arc length.
  The fitted pieces replace the catheter file's rest curvature.

Groups not fitted keep the catheter file's values. The optimiser works with the
logarithms of the modulus and the factors and with forces in mN and curvatures in 1/m;
:class:`ParameterSpec` converts each to SI and holds its bounds.

No ROS imports; SI units outside the optimiser's vector.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from magcath_ros.model.catheter import Catheter, CurvaturePiece

GROUPS = ("modulus", "forces", "sections", "rest-curvature")
DEFAULT_GROUPS = ("modulus", "forces")  # the paper's Section V-B
SECTION_SHARING = ("shared", "per-set")
MODULUS_BOUNDS = (1.0e6, 50.0e6)  # Pa, the maker's range (Section V-B)
STIFFNESS_FACTOR_BOUNDS = (0.1, 100.0)  # 1, relative to the bare tube
_AXES = {"x": 0, "y": 1, "z": 2}
_FD_STEP = 1.0e-6  # forward-difference step of ln(E), ln(factor), forces (mN) and curvatures (1/m)


@dataclass(frozen=True)
class ParameterSpec:
    """One entry u of the optimiser's vector.

    A ``positive`` parameter (the modulus, a stiffness factor) is fitted as its logarithm,
    u = ln(value / SI unit): the shapes depend on it through compliances, nearly linearly in
    ln(value), and its interval is then asymmetric as the data make it. Others are
    ``value = scale * u``. ``bounds`` (SI) limit the value; ``session`` is the index of the
    session it belongs to (``None``: shared by all); ``unit``/``display`` say how to print
    it (SI value times ``display``). ``std_limit`` (SI, relative to the value if
    ``relative``) is the standard deviation above which the data "hardly determine" it.
    """

    name: str
    group: str
    unit: str
    display: float
    session: int | None
    std_limit: float
    relative: bool = False
    positive: bool = False
    scale: float = 1.0
    bounds: tuple[float, float] = (-np.inf, np.inf)

    def value(self, u: float) -> float:
        """The SI value at the optimiser's ``u``."""
        return float(np.exp(u)) if self.positive else float(u) * self.scale

    def variable(self, value: float) -> float:
        """The optimiser's u for an SI value."""
        return float(np.log(value)) if self.positive else float(value) / self.scale

    def derivative(self, u: float) -> float:
        """d value / du at ``u`` (SI per optimiser unit)."""
        return float(np.exp(u)) if self.positive else self.scale

    @property
    def fd_step(self) -> float:
        """The forward-difference step of u (of ln(value) for a positive parameter)."""
        return _FD_STEP


def parse_groups(text: str | Sequence[str]) -> tuple[str, ...]:
    """``"modulus,sections"`` (or a sequence of names) as a tuple of groups, in :data:`GROUPS` order."""
    items = [p.strip() for p in text.split(",")] if isinstance(text, str) else [str(p).strip() for p in text]
    items = [p for p in items if p]
    unknown = [p for p in items if p not in GROUPS]
    if unknown:
        raise ValueError(f"unknown parameter group(s) {unknown} to fit; choose from {', '.join(GROUPS)}")
    if not items:
        raise ValueError(f"nothing to fit: name at least one of {', '.join(GROUPS)}")
    return tuple(g for g in GROUPS if g in items)


def parse_axes(text: str, what: str) -> tuple[int, ...]:
    """``"xz"`` as base-frame axis indices (0, 2); ``ValueError`` naming ``what``."""
    if not text or any(a not in _AXES for a in text) or len(set(text)) != len(text):
        raise ValueError(f"{what} must be letters of 'xyz' without repeats, got {text!r}")
    return tuple(_AXES[a] for a in text)


def with_parameters(base: Catheter, youngs_modulus: float, tip_force: Sequence[float]) -> Catheter:
    """``base`` with another modulus (Pa) and tip force (N, base frame)."""
    tube = dataclasses.replace(base.tube, youngs_modulus=float(youngs_modulus))
    fx, fy, fz = (float(v) for v in tip_force)
    return dataclasses.replace(base, tube=tube, tip_force=(fx, fy, fz))


def point_sets(base: Catheter) -> Catheter:
    """``base`` with every coil set a point (length 0, factor 1): the paper's model."""
    sets = tuple(dataclasses.replace(s, length=0.0, stiffness_factor=1.0) for s in base.coil_sets)
    return dataclasses.replace(base, coil_sets=sets)


class Parameterisation:
    """The parameter vector of a fit and the catheter of each session it describes.

    ``ValueError`` for an unknown group, bad axes, ``rest_pieces < 1``, or ``sections`` on
    a catheter without coil sections.
    """

    def __init__(
        self,
        base: Catheter,
        session_names: Sequence[str],
        groups: Sequence[str] = DEFAULT_GROUPS,
        *,
        force_axes: str = "x",
        curvature_axes: str = "y",
        rest_pieces: int = 1,
        sections: str = "shared",
    ) -> None:
        self.base = base
        self.session_names = tuple(session_names)
        self.groups = parse_groups(groups)
        self.force_axes = parse_axes(force_axes, "force_axes") if "forces" in self.groups else ()
        self.curvature_axes = parse_axes(curvature_axes, "curvature_axes") if "rest-curvature" in self.groups else ()
        if isinstance(rest_pieces, bool) or not isinstance(rest_pieces, (int, np.integer)) or rest_pieces < 1:
            raise ValueError(f"rest_pieces must be a positive integer, got {rest_pieces!r}")
        if sections not in SECTION_SHARING:
            raise ValueError(f"sections must be one of {SECTION_SHARING}, got {sections!r}")
        self.sectioned = tuple(i for i, s in enumerate(base.coil_sets) if s.length > 0.0)
        if "sections" in self.groups and not self.sectioned:
            raise ValueError(
                f"{base.source}: cannot fit sections: every coil set is a point (coil_sets[].length 0, the "
                "paper's model); give the sets their lengths in the catheter file"
            )
        length = base.tube.length
        edges = np.linspace(0.0, length, int(rest_pieces) + 1)
        self.pieces = tuple(zip(edges[:-1].tolist(), edges[1:].tolist(), strict=True))
        self.specs: list[ParameterSpec] = []
        self._build_specs(sections)

    def _build_specs(self, sections: str) -> None:
        add = self.specs.append
        if "modulus" in self.groups:
            add(ParameterSpec("youngs_modulus", "modulus", "MPa", 1e-6, None, 0.25, True, True, bounds=MODULUS_BOUNDS))
        self.shared_sections = sections == "shared"
        if "sections" in self.groups:
            names = (
                ["stiffness_factor"]
                if self.shared_sections
                else [f"stiffness_factor_{self.base.coil_sets[i].name}" for i in self.sectioned]
            )
            for name in names:
                add(ParameterSpec(name, "sections", "", 1.0, None, 0.25, True, True, bounds=STIFFNESS_FACTOR_BOUNDS))
        for k, session in enumerate(self.session_names):
            for a in self.force_axes:
                # 0.25 mN moves the free tip of the prototype by about 4 mm.
                add(ParameterSpec(f"tip_force_{'xyz'[a]}[{session}]", "forces", "mN", 1e3, k, 0.25e-3, scale=1e-3))
            for a in self.curvature_axes:
                for p in range(len(self.pieces)):
                    piece = "" if len(self.pieces) == 1 else f"_piece{p + 1}"
                    # 0.25 1/m bends the free tip of the prototype by about 3 mm.
                    add(ParameterSpec(f"rest_curvature_{'xyz'[a]}{piece}[{session}]", "rest-curvature", "1/m", 1.0,
                                      k, 0.25))  # fmt: skip

    # -- the vector ---------------------------------------------------------------

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.specs]

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of the optimiser's vector."""
        lower = [s.variable(s.bounds[0]) if np.isfinite(s.bounds[0]) else -np.inf for s in self.specs]
        upper = [s.variable(s.bounds[1]) if np.isfinite(s.bounds[1]) else np.inf for s in self.specs]
        return np.array(lower), np.array(upper)

    def values(self, x: np.ndarray) -> np.ndarray:
        """The SI values at the optimiser's vector ``x``."""
        return np.array([s.value(u) for s, u in zip(self.specs, x, strict=True)])

    def derivatives(self, x: np.ndarray) -> np.ndarray:
        """d(SI values)/d(x), elementwise."""
        return np.array([s.derivative(u) for s, u in zip(self.specs, x, strict=True)])

    def columns(self, session: int) -> list[int]:
        """The parameters that move session ``session``'s shapes: the shared ones and its own."""
        return [j for j, s in enumerate(self.specs) if s.session is None or s.session == session]

    def _indices(self, group: str, session: int | None) -> list[int]:
        return [j for j, s in enumerate(self.specs) if s.group == group and s.session == session]

    def catheter(self, x: np.ndarray, session: int) -> Catheter:
        """The catheter of session ``session`` at the optimiser's vector ``x``."""
        base = self.base
        v = self.values(x)
        tube, sets, force, rest = base.tube, base.coil_sets, base.tip_force, base.rest_curvature
        if "modulus" in self.groups:
            tube = dataclasses.replace(tube, youngs_modulus=float(v[self._indices("modulus", None)[0]]))
        if "sections" in self.groups:
            factors = np.broadcast_to(v[self._indices("sections", None)], len(self.sectioned))
            per_set = dict(zip(self.sectioned, factors, strict=True))
            sets = tuple(
                dataclasses.replace(s, stiffness_factor=float(per_set[i])) if i in per_set else s
                for i, s in enumerate(sets)
            )
        if self.force_axes:
            f = np.asarray(force, dtype=float).copy()
            f[list(self.force_axes)] = v[self._indices("forces", session)]
            force = (float(f[0]), float(f[1]), float(f[2]))
        if self.curvature_axes:
            kappa = v[self._indices("rest-curvature", session)].reshape(len(self.curvature_axes), len(self.pieces))
            rest = tuple(
                CurvaturePiece(lo, hi, _curvature_vector(self.curvature_axes, kappa[:, p]))
                for p, (lo, hi) in enumerate(self.pieces)
            )
        return dataclasses.replace(base, tube=tube, coil_sets=sets, tip_force=force, rest_curvature=rest)

    def shared_catheter(self, x: np.ndarray) -> Catheter:
        """The session-independent part at ``x``: modulus and section stiffness fitted, the
        file's tip force and rest curvature (what the fitted catheter YAML holds)."""
        fitted = self.catheter(x, 0) if self.session_names else self.base
        return dataclasses.replace(fitted, tip_force=self.base.tip_force, rest_curvature=self.base.rest_curvature)

    def tip_force(self, x: np.ndarray, session: int) -> np.ndarray:
        """Session ``session``'s tip force (N, base frame) at ``x``."""
        return np.asarray(self.catheter(x, session).tip_force, dtype=float)

    def initial(self, rest_tips: Sequence[np.ndarray], initial_modulus: float | None = None) -> np.ndarray:
        """A start: the file's modulus (or ``initial_modulus``, Pa) and factors, clipped into
        their bounds; each session's rest shape from the linear estimate of its measured rest
        tip ``rest_tips[k]`` (m, base frame): by the tip force when forces are fitted, else by
        the uniform curvature.

        A tip force F on a weightless cantilever moves the tip by F L^3 / (3 E I), a uniform
        curvature kappa by kappa L^2 / 2; the hanging catheter's weight stiffens it, so these
        are rough but safe starts.
        """
        values = np.zeros(len(self.specs))
        length = self.base.tube.length
        e = self.base.tube.youngs_modulus if initial_modulus is None else float(initial_modulus)
        factors = [self.base.coil_sets[i].stiffness_factor for i in self.sectioned]
        values[self._indices("modulus", None)] = e
        if "sections" in self.groups:
            values[self._indices("sections", None)] = [float(np.mean(factors))] if self.shared_sections else factors
        for j, s in enumerate(self.specs):
            lo, hi = s.bounds
            if np.isfinite(lo):  # inside the bounds, by 0.1 % of their ratio
                values[j] = float(np.clip(values[j], lo * (hi / lo) ** 1e-3, hi * (lo / hi) ** 1e-3))
        ei = float(values[self._indices("modulus", None)[0]] if "modulus" in self.groups else e)
        ei *= self.base.tube.second_moment
        for k, tip in enumerate(rest_tips):
            if self.force_axes and not self.curvature_axes:
                for j, a in zip(self._indices("forces", k), self.force_axes, strict=True):
                    if a != 2:
                        values[j] = 3.0 * ei * tip[a] / length**3
            if self.curvature_axes:
                # kappa_y bends the tip towards +x, kappa_x towards -y.
                estimate = {0: -2.0 * tip[1] / length**2, 1: 2.0 * tip[0] / length**2, 2: 0.0}
                values[self._indices("rest-curvature", k)] = np.repeat(
                    [estimate[a] for a in self.curvature_axes], len(self.pieces)
                )
        return np.array([s.variable(v) for s, v in zip(self.specs, values, strict=True)])


def _curvature_vector(axes: Sequence[int], values: np.ndarray) -> tuple[float, float, float]:
    kappa = [0.0, 0.0, 0.0]
    for a, v in zip(axes, values, strict=True):
        kappa[a] = float(v)
    return (kappa[0], kappa[1], kappa[2])
