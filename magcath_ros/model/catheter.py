"""The catheter description: tube, environment, coil sets, dead loads.

Units are SI throughout the model package: metres, kilograms, seconds,
newtons, pascals, amperes, tesla; vectors in the base frame (the clamp: z along
the undeformed catheter, base to tip) unless a name says otherwise.

A description is read from YAML by :func:`load_catheter` and validated there;
every error is a ``ValueError`` that names the file and the field.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml


@dataclass(frozen=True)
class Tube:
    """The elastic tube: a hollow circular section (I_xy = 0, I_x = I_y)."""

    length: float  # m
    outer_diameter: float  # m
    inner_diameter: float  # m
    youngs_modulus: float  # Pa
    poisson_ratio: float  # 1
    density: float  # kg/m^3, of the tube wall
    #: s: the wall's Kelvin-Voigt internal damping, read only by the dynamic model
    #: (:func:`magcath_ros.model.dyn_kernels.add_internal_damping`); 0 = perfectly elastic.
    retardation_time: float = 0.0

    @property
    def wall_area(self) -> float:
        """Cross-section of the wall, m^2."""
        return math.pi / 4.0 * (self.outer_diameter**2 - self.inner_diameter**2)

    @property
    def second_moment(self) -> float:
        """I_x = I_y of the section, m^4."""
        return math.pi / 64.0 * (self.outer_diameter**4 - self.inner_diameter**4)

    @property
    def polar_moment(self) -> float:
        """J = 2 I for the tube, m^4."""
        return 2.0 * self.second_moment

    @property
    def shear_modulus(self) -> float:
        """G = E / (2 (1 + nu)), Pa."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def bending_stiffness(self) -> float:
        """E I, N m^2."""
        return self.youngs_modulus * self.second_moment

    @property
    def torsional_stiffness(self) -> float:
        """G J, N m^2."""
        return self.shear_modulus * self.polar_moment


#: K/W (= degC/W): the Joule heating of an MR steering microcoil catheter measured at zero
#: flow, the worst case of the three flows measured (23 degC/W at 0, 13 at 0.28 cm^3/s,
#: 7.9 at 1 cm^3/s): Settecase et al., "Steerable catheter microcoils for interventional
#: MRI: reducing resistive heating", Acad Radiol 2011.
DEFAULT_THERMAL_RESISTANCE = 23.0


@dataclass(frozen=True)
class CoilThermal:
    """A coil's first-order thermal model: Joule heat ``I^2 resistance`` raises its
    temperature towards ``thermal_resistance * I^2 resistance`` with ``time_constant``.

    ``resistance`` has no default (it depends on the winding): ``None`` means unknown,
    and the supervisor refuses to drive such a coil. ``thermal_resistance`` defaults to
    :data:`DEFAULT_THERMAL_RESISTANCE`. ``time_constant`` defaults to 0, no thermal inertia
    (the coil at its steady temperature at once): without a measured value that is the
    conservative assumption, since any real inertia only slows the heating.
    """

    resistance: float | None = None  # ohm
    thermal_resistance: float = DEFAULT_THERMAL_RESISTANCE  # K/W
    time_constant: float = 0.0  # s


@dataclass(frozen=True)
class Coil:
    """One coil: moment ``turns * current * area * axis`` (eq. (1)-(2)).

    ``axis`` is a unit vector in the catheter's local frame at its set's position.
    """

    name: str
    turns: float  # 1
    area: float  # m^2 enclosed by one turn
    axis: tuple[float, float, float]  # unit, local frame
    max_current: float  # A
    thermal: CoilThermal = CoilThermal()

    @property
    def moment_per_ampere(self) -> np.ndarray:
        """Magnetic moment per ampere in the local frame, A m^2 / A."""
        return self.turns * self.area * np.asarray(self.axis)


@dataclass(frozen=True)
class CoilSet:
    """Coils wound on one section of the tube.

    The section ends at ``position`` (its distal end, m of arc length from the
    clamp) and reaches ``length`` towards the clamp. With ``length == 0`` (the
    default) the set is a point, as in the paper: its torque and weight act at
    ``position``. With ``length > 0`` (beyond the paper) its torque and weight
    are spread uniformly along the section, and the windings make the section
    ``stiffness_factor`` times as stiff in bending and torsion as the bare tube.
    """

    name: str
    position: float  # m of arc length from the clamp, the section's distal end
    mass: float  # kg
    coils: tuple[Coil, ...]
    length: float = 0.0  # m, along the tube towards the clamp
    stiffness_factor: float = 1.0  # 1, relative to the bare tube

    @property
    def start(self) -> float:
        """Arc length of the section's proximal end, m."""
        return self.position - self.length


@dataclass(frozen=True)
class CurvaturePiece:
    """The unloaded catheter's curvature on ``[start, end]`` of arc length (m):
    kappa_x, kappa_y (bending) and the twist, 1/m, in the local frame."""

    start: float  # m
    end: float  # m
    curvature: tuple[float, float, float]  # 1/m


@dataclass(frozen=True)
class FluidEnvironment:
    """The fluid's dynamic parameters (optional keys of the YAML's ``environment``), which
    only the dynamic model (:mod:`magcath_ros.model.dynamics`) reads; the fluid's density
    and gravity are the :class:`Catheter`'s.

    Per unit length of tube of outer diameter D, with v_n and v_t the normal and tangential
    velocity of its axis in the (still) fluid of density rho and viscosity mu, the fluid acts with

    * added mass ``added_mass_coefficient * rho * pi D^2 / 4`` on normal accelerations
      (the displaced water; the lumen's water moves with the tube in any case);
    * Morison's quadratic normal drag ``-1/2 rho normal_drag_coefficient D |v_n| v_n``;
    * a linear viscous normal drag ``-viscous_drag_coefficient * mu * v_n`` (so that small
      motions decay), and half of it tangentially;
    * a quadratic tangential skin drag ``-1/2 rho tangential_drag_coefficient pi D |v_t| v_t``.

    The defaults are the catheter in water; each is an assumption stated in
    ``msg_config/prototype.yaml``.
    """

    fluid_viscosity: float = 1.0e-3  # Pa s
    added_mass_coefficient: float = 1.0  # 1
    normal_drag_coefficient: float = 1.2  # 1
    viscous_drag_coefficient: float = 8.0 * math.pi  # 1
    tangential_drag_coefficient: float = 0.01  # 1


@dataclass(frozen=True)
class Catheter:
    """A whole description: what :func:`load_catheter` returns."""

    tube: Tube
    fluid_density: float  # kg/m^3
    gravity: tuple[float, float, float]  # m/s^2, base frame
    coil_sets: tuple[CoilSet, ...]
    tip_force: tuple[float, float, float] = (0.0, 0.0, 0.0)  # N, base frame
    tip_moment: tuple[float, float, float] = (0.0, 0.0, 0.0)  # N m, base frame
    rest_curvature: tuple[CurvaturePiece, ...] = ()  # straight where no piece covers
    fluid: FluidEnvironment = FluidEnvironment()  # the dynamic model's fluid parameters
    source: str = field(default="<memory>", compare=False)

    @property
    def coils(self) -> tuple[Coil, ...]:
        return tuple(c for s in self.coil_sets for c in s.coils)

    @property
    def coil_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.coils)

    @property
    def distributed_load(self) -> np.ndarray:
        """Net weight of the tube per unit length, N/m: (rho - rho_fluid) A g.

        The lumen is taken as fluid-filled, so only the wall counts.
        """
        return (self.tube.density - self.fluid_density) * self.tube.wall_area * np.asarray(self.gravity)


_SECTIONS = {
    "catheter": {"length", "outer_diameter", "inner_diameter", "youngs_modulus", "poisson_ratio", "density"},
    "environment": {"fluid_density", "gravity"},
}
_FLUID_KEYS = tuple(FluidEnvironment.__dataclass_fields__)
_OPTIONAL = {"catheter": frozenset({"rest_curvature", "retardation_time"}), "environment": frozenset(_FLUID_KEYS)}
_COIL_SET_KEYS = {"name", "position", "mass", "coils"}
_COIL_SET_OPTIONAL = frozenset({"length", "stiffness_factor"})
_PIECE_KEYS = {"from", "to", "curvature"}
_COIL_KEYS = {"name", "turns", "area", "axis", "max_current"}
_COIL_THERMAL_KEYS = frozenset({"resistance", "thermal_resistance", "thermal_time_constant"})
_LOAD_KEYS = {"tip_force", "tip_moment"}


class _Checker:
    """Validation helpers whose messages name the file and the field."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, what: str) -> ValueError:
        return ValueError(f"{self.source}: {where}: {what}")

    def keys(self, where: str, data: Any, required: set[str], optional: frozenset[str] = frozenset()) -> None:
        if not isinstance(data, Mapping):
            raise self.fail(where, f"expected a mapping, got {type(data).__name__}")
        unknown = set(data) - required - optional
        if unknown:
            raise self.fail(where, f"unknown key(s) {sorted(unknown)}; allowed: {sorted(required | optional)}")
        missing = required - set(data)
        if missing:
            raise self.fail(where, f"missing key(s) {sorted(missing)}")

    def number(self, where: str, value: Any, *, positive: bool = False, non_negative: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(where, f"expected a number, got {value!r}")
        x = float(value)
        if not math.isfinite(x):
            raise self.fail(where, f"must be finite, got {value!r}")
        if positive and x <= 0.0:
            raise self.fail(where, f"must be positive, got {value!r}")
        if non_negative and x < 0.0:
            raise self.fail(where, f"must not be negative, got {value!r}")
        return x

    def vector(self, where: str, value: Any) -> tuple[float, float, float]:
        if not isinstance(value, (list, tuple)) or len(value) != 3:
            raise self.fail(where, f"expected a list of 3 numbers, got {value!r}")
        x, y, z = (self.number(f"{where}[{i}]", v) for i, v in enumerate(value))
        return (x, y, z)

    def name(self, where: str, value: Any) -> str:
        if not isinstance(value, str) or not value.strip():
            raise self.fail(where, f"expected a non-empty string, got {value!r}")
        return value


def catheter_from_dict(data: Any, source: str = "<memory>") -> Catheter:
    """Validate a parsed description (the YAML's structure) into a :class:`Catheter`."""
    check = _Checker(source)
    check.keys("top level", data, {"catheter", "environment", "coil_sets"}, frozenset({"external_loads"}))
    for section, required in _SECTIONS.items():
        check.keys(section, data[section], required, _OPTIONAL[section])
    c = data["catheter"]
    tube = _tube(check, c)
    env = data["environment"]
    fluid_density = check.number("environment.fluid_density", env["fluid_density"], non_negative=True)
    gravity = check.vector("environment.gravity", env["gravity"])
    default_fluid = FluidEnvironment()
    fluid = FluidEnvironment(
        **{
            key: check.number(f"environment.{key}", env.get(key, getattr(default_fluid, key)), non_negative=True)
            for key in _FLUID_KEYS
        }
    )

    sets_data = data["coil_sets"]
    if sets_data is None:
        sets_data = []
    if not isinstance(sets_data, list):
        raise check.fail("coil_sets", f"expected a list (possibly empty), got {type(sets_data).__name__}")
    seen: set[str] = set()  # the coil names so far, each unique across the sets
    coil_sets = [_coil_set(check, f"coil_sets[{i}]", s, tube.length, seen) for i, s in enumerate(sets_data)]
    _check_sections_apart(check, coil_sets)

    loads = data.get("external_loads") or {}
    check.keys("external_loads", loads, set(), frozenset(_LOAD_KEYS))
    zero = [0.0, 0.0, 0.0]
    return Catheter(
        tube=tube,
        fluid_density=fluid_density,
        gravity=gravity,
        coil_sets=tuple(coil_sets),
        tip_force=check.vector("external_loads.tip_force", loads.get("tip_force", zero)),
        tip_moment=check.vector("external_loads.tip_moment", loads.get("tip_moment", zero)),
        rest_curvature=_rest_curvature(check, c.get("rest_curvature"), tube.length),
        fluid=fluid,
        source=source,
    )


def _tube(check: _Checker, c: Mapping[str, Any]) -> Tube:
    """``catheter``: the tube's geometry and material."""
    tube = Tube(
        length=check.number("catheter.length", c["length"], positive=True),
        outer_diameter=check.number("catheter.outer_diameter", c["outer_diameter"], positive=True),
        inner_diameter=check.number("catheter.inner_diameter", c["inner_diameter"], non_negative=True),
        youngs_modulus=check.number("catheter.youngs_modulus", c["youngs_modulus"], positive=True),
        poisson_ratio=check.number("catheter.poisson_ratio", c["poisson_ratio"]),
        density=check.number("catheter.density", c["density"], non_negative=True),
        retardation_time=check.number("catheter.retardation_time", c.get("retardation_time", 0.0), non_negative=True),
    )
    if tube.inner_diameter >= tube.outer_diameter:
        raise check.fail(
            "catheter.inner_diameter",
            f"must be below outer_diameter ({tube.inner_diameter} >= {tube.outer_diameter})",
        )
    if not -1.0 < tube.poisson_ratio < 0.5:
        raise check.fail("catheter.poisson_ratio", f"must lie in (-1, 0.5), got {tube.poisson_ratio}")
    return tube


def _coil_set(check: _Checker, where: str, s: Any, length: float, seen: set[str]) -> CoilSet:
    """One entry of ``coil_sets`` (``where``) on a tube of ``length`` (m); its coils' names join ``seen``."""
    check.keys(where, s, _COIL_SET_KEYS, _COIL_SET_OPTIONAL)
    set_name = check.name(f"{where}.name", s["name"])
    position = check.number(f"{where}.position", s["position"])
    if not 0.0 <= position <= length:
        raise check.fail(f"{where}.position", f"must lie in [0, length={length}], got {position}")
    mass = check.number(f"{where}.mass", s["mass"], non_negative=True)
    section_length = check.number(f"{where}.length", s.get("length", 0.0), non_negative=True)
    if section_length > position:
        raise check.fail(
            f"{where}.length",
            f"the section [{position - section_length:.6g}, {position:.6g}] m reaches past the clamp "
            f"(length {section_length} > position {position})",
        )
    stiffness_factor = check.number(f"{where}.stiffness_factor", s.get("stiffness_factor", 1.0), positive=True)
    if section_length == 0.0 and stiffness_factor != 1.0:
        raise check.fail(f"{where}.stiffness_factor", "applies to a section: give the set a length > 0")
    if not isinstance(s["coils"], list):
        raise check.fail(f"{where}.coils", "expected a list of coils")
    coils = tuple(_coil(check, f"{where}.coils[{j}]", k, seen) for j, k in enumerate(s["coils"]))
    return CoilSet(
        name=set_name,
        position=position,
        mass=mass,
        coils=coils,
        length=section_length,
        stiffness_factor=stiffness_factor,
    )


def _coil(check: _Checker, cw: str, k: Any, seen: set[str]) -> Coil:
    """One coil of a set (``cw``), its name not in ``seen`` (which it joins); the axis normalised."""
    check.keys(cw, k, _COIL_KEYS, _COIL_THERMAL_KEYS)
    name = check.name(f"{cw}.name", k["name"])
    if name in seen:
        raise check.fail(f"{cw}.name", f"duplicate coil name {name!r}")
    seen.add(name)
    axis = np.asarray(check.vector(f"{cw}.axis", k["axis"]))
    norm = float(np.linalg.norm(axis))
    if norm == 0.0:
        raise check.fail(f"{cw}.axis", "must not be the zero vector")
    ax, ay, az = (axis / norm).tolist()
    return Coil(
        name=name,
        turns=check.number(f"{cw}.turns", k["turns"], positive=True),
        area=check.number(f"{cw}.area", k["area"], positive=True),
        axis=(ax, ay, az),
        max_current=check.number(f"{cw}.max_current", k["max_current"], positive=True),
        thermal=_coil_thermal(check, cw, k),
    )


def _coil_thermal(check: _Checker, where: str, data: Mapping[str, Any]) -> CoilThermal:
    """A coil's optional ``resistance`` (ohm), ``thermal_resistance`` (K/W) and
    ``thermal_time_constant`` (s); absent ones take :class:`CoilThermal`'s defaults."""
    default = CoilThermal()
    resistance = data.get("resistance")
    return CoilThermal(
        resistance=None if resistance is None else check.number(f"{where}.resistance", resistance, positive=True),
        thermal_resistance=check.number(
            f"{where}.thermal_resistance", data.get("thermal_resistance", default.thermal_resistance), positive=True
        ),
        time_constant=check.number(
            f"{where}.thermal_time_constant", data.get("thermal_time_constant", default.time_constant),
            non_negative=True,
        ),
    )  # fmt: skip


def _check_sections_apart(check: _Checker, coil_sets: list[CoilSet]) -> None:
    """Coil sections may touch but not overlap, nor hold another set inside them."""
    order = sorted(range(len(coil_sets)), key=lambda i: coil_sets[i].position)
    for a, b in itertools.pairwise(order):
        first, second = coil_sets[a], coil_sets[b]
        if second.start < first.position - 1e-12:
            raise check.fail(
                f"coil_sets[{b}].length",
                f"section {second.name!r} [{second.start:.6g}, {second.position:.6g}] m overlaps "
                f"coil set {first.name!r}, which ends at {first.position:.6g} m",
            )


def _rest_curvature(check: _Checker, data: Any, length: float) -> tuple[CurvaturePiece, ...]:
    """``catheter.rest_curvature``: absent (straight), 3 numbers (uniform), or a list of
    ``{from, to, curvature}`` pieces that lie in [0, length] and do not overlap."""
    where = "catheter.rest_curvature"
    if data is None:
        return ()
    if not isinstance(data, list) or not any(isinstance(v, Mapping) for v in data):
        if isinstance(data, list) and len(data) == 3:
            return (CurvaturePiece(0.0, length, check.vector(where, data)),)
        raise check.fail(where, f"expected 3 numbers (uniform, 1/m) or a list of {{from, to, curvature}}, got {data!r}")
    pieces: list[CurvaturePiece] = []
    for i, piece in enumerate(data):
        pw = f"{where}[{i}]"
        check.keys(pw, piece, _PIECE_KEYS)
        start = check.number(f"{pw}.from", piece["from"])
        end = check.number(f"{pw}.to", piece["to"])
        if not 0.0 <= start < end <= length:
            raise check.fail(pw, f"must satisfy 0 <= from < to <= length={length}, got from={start}, to={end}")
        pieces.append(CurvaturePiece(start, end, check.vector(f"{pw}.curvature", piece["curvature"])))
    pieces.sort(key=lambda p: p.start)
    for a, b in itertools.pairwise(pieces):
        if b.start < a.end:
            raise check.fail(where, f"pieces [{a.start}, {a.end}] and [{b.start}, {b.end}] m overlap")
    return tuple(pieces)


class YamlLoader(yaml.SafeLoader):
    """SafeLoader that also reads ``10.15e6`` as a float (YAML 1.2), not as a string."""


YamlLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:\d+\.?\d*|\.\d+)[eE][-+]?\d+$"),
    list("-+0123456789."),
)


def read_yaml(path: str | Path) -> Any:
    """Parse a YAML file with :class:`YamlLoader`."""
    with open(path) as stream:
        return yaml.load(stream, Loader=YamlLoader)


def read_yaml_file(path: str | Path, what: str) -> Any:
    """Parse a YAML file holding ``what``; ``ValueError`` naming the file if it cannot be read or parsed."""
    path = Path(path)
    try:
        return read_yaml(path)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read {what}: {exc}") from exc
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML: {exc}") from exc


def load_catheter(path: str | Path) -> Catheter:
    """Read and validate a catheter YAML file (see ``msg_config/prototype.yaml``)."""
    return catheter_from_dict(read_yaml_file(path, "catheter description"), source=str(path))


def catheter_to_dict(catheter: Catheter) -> dict[str, Any]:
    """The YAML structure of ``catheter`` (inverse of :func:`catheter_from_dict`)."""
    t = catheter.tube
    return {
        "catheter": {
            "length": t.length,
            "outer_diameter": t.outer_diameter,
            "inner_diameter": t.inner_diameter,
            "youngs_modulus": t.youngs_modulus,
            "poisson_ratio": t.poisson_ratio,
            "density": t.density,
            **({"retardation_time": t.retardation_time} if t.retardation_time > 0.0 else {}),
            **(
                {
                    "rest_curvature": [
                        {"from": p.start, "to": p.end, "curvature": list(p.curvature)} for p in catheter.rest_curvature
                    ]
                }
                if catheter.rest_curvature
                else {}
            ),
        },
        "environment": {
            "fluid_density": catheter.fluid_density,
            "gravity": list(catheter.gravity),
            **{key: getattr(catheter.fluid, key) for key in _FLUID_KEYS},
        },
        "coil_sets": [
            {
                "name": s.name,
                "position": s.position,
                "mass": s.mass,
                **({"length": s.length, "stiffness_factor": s.stiffness_factor} if s.length > 0.0 else {}),
                "coils": [
                    {
                        "name": c.name,
                        "turns": c.turns,
                        "area": c.area,
                        "axis": list(c.axis),
                        "max_current": c.max_current,
                        **({"resistance": c.thermal.resistance} if c.thermal.resistance is not None else {}),
                        "thermal_resistance": c.thermal.thermal_resistance,
                        "thermal_time_constant": c.thermal.time_constant,
                    }
                    for c in s.coils
                ],
            }
            for s in catheter.coil_sets
        ],
        "external_loads": {"tip_force": list(catheter.tip_force), "tip_moment": list(catheter.tip_moment)},
    }
