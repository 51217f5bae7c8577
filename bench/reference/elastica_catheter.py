"""The catheter in PyElastica (Cosserat rod dynamics): an independent step response.

PyElastica (``pip install pyelastica``, the ``bench`` extra) is code that no one here wrote. This
module drives its ``CosseratRod`` with the catheter's loads and nothing of the package's model: it
reads only the catheter's data through the package's YAML loader. SI units throughout; the base
frame is the clamp's (z along the undeformed catheter, base to tip).

The rod
-------
PyElastica's sections are solid discs. The tube is a disc of the equivalent radius
r = sqrt(4 I / A_wall), with E scaled so that EI is the tube's (then EA and GJ = EI / (1 + nu) are
the tube's as well, and the rotary inertia per mass is the tube's), and a density that makes
rho A the catheter's mass per length: the wall, the lumen's water and the added mass
``Ca rho_f pi D^2 / 4`` of the displaced water. PyElastica has no directional mass, so the added
mass acts on axial accelerations too (they are tiny: the rod is nearly inextensible). A coil set's
mass is added to the nodes of its section, spread as its weight and torque are. The first node and
the first element's frame are clamped (``OneEndFixedBC``).

The loads (:class:`CatheterLoads`, an external forcing)
-------------------------------------------------------
* The tube's weight net of buoyancy, (rho - rho_f) A_wall g per length, and each set's weight
  M g without buoyancy (as ``magcath_ros/model/catheter.py`` states for the deflection model),
  spread over its section, as node forces.
* The coil couples: a set's moment mu = sum_coils turns I area axis, in the set's material frame,
  in the uniform field B (base frame): (R mu) x B per set, spread uniformly over its section, as
  element couples (PyElastica takes couples in the element's material frame: mu x (Q B), with Q
  the director matrix, rows the material axes in the base frame). A point set (length 0) acts on
  the element that holds its position.
* The fluid (the law of the package's ``FluidEnvironment``, whose coefficients are read from the
  catheter's ``environment`` when the loader provides them, else the same defaults), per unit
  length, with v_n, v_t the node velocity across and along the local tangent::

      f = -1/2 rho_f C_d D |v_n| v_n - C_v mu_f v_n - C_v mu_f / 2 v_t - 1/2 rho_f C_t pi D |v_t| v_t

  on each node's share of the length (half an element at the ends).

Time stepping is PyElastica's explicit ``PositionVerlet``; its step must stay below a fraction
(:data:`COURANT`) of the time the rod's axial waves take to cross an element.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from magcath_ros.model.catheter import Catheter

__all__ = ["COURANT", "FluidLaw", "StepResponse", "fluid_law", "rod_properties", "step_response"]

#: The default time step's fraction of the time an axial wave takes to cross an element,
#: dt = COURANT dx / sqrt(EA / (rho A)): 0.35 ran stably on the prototype in water, 0.69 blew up.
COURANT = 0.3


@dataclass(frozen=True)
class FluidLaw:
    """The fluid's coefficients (1, except the viscosity in Pa s); see the module docstring."""

    fluid_viscosity: float = 1.0e-3
    added_mass_coefficient: float = 1.0
    normal_drag_coefficient: float = 1.2
    viscous_drag_coefficient: float = 8.0 * math.pi
    tangential_drag_coefficient: float = 0.01


def fluid_law(catheter: Catheter) -> FluidLaw:
    """The catheter's fluid coefficients, where its loader provides them (``catheter.fluid``),
    else :class:`FluidLaw`'s defaults (the issue's Cd 1.2, Ca 1)."""
    given = getattr(catheter, "fluid", None)
    if given is None:
        return FluidLaw()
    return FluidLaw(**{k: float(getattr(given, k)) for k in FluidLaw.__dataclass_fields__})


@dataclass(frozen=True)
class RodProperties:
    """The equivalent disc rod of the tube and what it carries (SI)."""

    radius: float  # m, the equivalent disc's
    youngs_modulus: float  # Pa, so that E I is the tube's
    shear_modulus: float  # Pa
    density: float  # kg/m^3, so that rho A is the mass per length
    mass_per_length: float  # kg/m: wall, lumen water, added mass
    weight_per_length: np.ndarray  # (3,) N/m, net of buoyancy


def rod_properties(
    catheter: Catheter, water: bool = True, law: FluidLaw | None = None, gravity: bool = True
) -> RodProperties:
    """The disc rod of the module docstring; ``water=False``: in vacuum; ``gravity=False``: no weight."""
    law = law or fluid_law(catheter)
    t = catheter.tube
    rho_f = catheter.fluid_density if water else 0.0
    radius = math.sqrt(4.0 * t.second_moment / t.wall_area)
    disc_area = math.pi * radius**2
    disc_inertia = math.pi * radius**4 / 4.0
    e_eq = t.bending_stiffness / disc_inertia
    outer = math.pi / 4.0 * t.outer_diameter**2
    lumen = math.pi / 4.0 * t.inner_diameter**2
    mass = t.density * t.wall_area + rho_f * (lumen + law.added_mass_coefficient * outer)
    return RodProperties(
        radius=radius,
        youngs_modulus=e_eq,
        shear_modulus=e_eq / (2.0 * (1.0 + t.poisson_ratio)),
        density=mass / disc_area,
        mass_per_length=mass,
        weight_per_length=(t.density - rho_f) * t.wall_area * np.asarray(catheter.gravity, float) * float(gravity),
    )


@dataclass(frozen=True)
class StepResponse:
    """PyElastica's tip trajectory: ``times`` (K,) s, ``tip`` (K, 3) m, base frame."""

    times: np.ndarray
    tip: np.ndarray
    elements: int
    dt: float  # s
    wall_time: float  # s
    cpu_time: float  # s, this process's
    finite: bool  # False: the run blew up (the trace stops there)
    message: str


def _overlaps(edges: np.ndarray, start: float, end: float) -> np.ndarray:
    """Length of each element [edges[k], edges[k+1]] inside [start, end], m."""
    return np.clip(np.minimum(edges[1:], end) - np.maximum(edges[:-1], start), 0.0, None)


def _section_weights(edges: np.ndarray, start: float, end: float) -> np.ndarray:
    """Each element's share (summing to 1) of a set on [start, end]; a point set: its element."""
    if end - start > 0.0:
        share = _overlaps(edges, start, end)
        return share / share.sum()
    share = np.zeros(len(edges) - 1)
    share[int(np.clip(np.searchsorted(edges, end) - 1, 0, len(share) - 1))] = 1.0
    return share


def _to_nodes(per_element: np.ndarray) -> np.ndarray:
    """Half of each element's quantity to each of its two nodes."""
    out = np.zeros((*per_element.shape[:-1], per_element.shape[-1] + 1))
    out[..., :-1] += 0.5 * per_element
    out[..., 1:] += 0.5 * per_element
    return out


def _currents_vector(catheter: Catheter, currents: Sequence[float] | Mapping[str, float]) -> np.ndarray:
    names = catheter.coil_names
    if isinstance(currents, Mapping):
        unknown = set(currents) - set(names)
        if unknown:
            raise ValueError(f"unknown coil(s) {sorted(unknown)}; the catheter's: {list(names)}")
        return np.array([float(currents.get(n, 0.0)) for n in names])
    vector = np.asarray(currents, float).reshape(-1)
    if vector.shape != (len(names),):
        raise ValueError(f"expected {len(names)} currents ({list(names)}), got {vector.shape[0]}")
    return vector


def step_response(
    catheter: Catheter,
    currents: Sequence[float] | Mapping[str, float],
    field: Sequence[float],
    duration: float = 3.0,
    elements: int = 50,
    dt: float | None = None,
    sample_interval: float = 2e-3,
    water: bool = True,
    drag: bool = True,
    gravity: bool = True,
) -> StepResponse:
    """The tip's motion after a current step at t = 0, from rest with no current.

    The rest state is the catheter hanging straight under gravity (gravity must lie along +z or be
    zero, no rest curvature, no tip loads: ``ValueError`` otherwise); it starts stretched by its
    weight's tension so that no axial wave is launched. ``water=False``: in vacuum; ``drag=False``:
    the fluid's mass and buoyancy but none of its forces; ``gravity=False``: no weight.
    ``currents`` as ``DeflectionModel.solve`` takes them (in ``catheter.coil_names`` order, or a
    mapping by name), ``field`` (T, base frame).
    """
    import elastica as ea

    g = np.asarray(catheter.gravity, float) * (1.0 if gravity else 0.0)
    if np.hypot(g[0], g[1]) > 1e-12 * max(1.0, float(np.linalg.norm(g))) or g[2] < 0.0:
        raise ValueError(f"gravity {g.tolist()} does not hang the catheter straight along +z")
    if catheter.rest_curvature or any(catheter.tip_force) or any(catheter.tip_moment):
        raise ValueError("the rest shape is not straight (rest curvature or tip loads)")
    law = fluid_law(catheter)
    rod_p = rod_properties(catheter, water, law, gravity)
    length = catheter.tube.length
    wave_speed = math.sqrt(catheter.tube.youngs_modulus * catheter.tube.wall_area / rod_p.mass_per_length)
    dt = COURANT * length / elements / wave_speed if dt is None else dt
    b_base = np.asarray(field, float).reshape(3)
    current_vector = _currents_vector(catheter, currents)

    edges = np.linspace(0.0, length, elements + 1)
    dl = length / elements
    set_mass_nodes = np.zeros(elements + 1)  # kg
    set_weight_nodes = np.zeros((3, elements + 1))  # N
    couple_share = []  # per set: (element shares, mu in the set's material frame per A m^2)
    column = 0
    for s in catheter.coil_sets:
        share = _section_weights(edges, s.start, s.position)
        set_mass_nodes += _to_nodes(s.mass * share)
        set_weight_nodes += _to_nodes(np.outer(s.mass * g, share))
        mu = np.zeros(3)
        for coil in s.coils:
            mu += coil.moment_per_ampere * current_vector[column]
            column += 1
        couple_share.append((share, mu))
    couple_elements = np.array([sh for sh, _ in couple_share])  # (sets, n)
    mu_sets = np.array([mu for _, mu in couple_share])  # (sets, 3)
    tube_weight_nodes = _to_nodes(np.outer(rod_p.weight_per_length * dl, np.ones(elements)))
    weight_nodes = tube_weight_nodes + set_weight_nodes
    node_length = _to_nodes(np.full(elements, dl))
    fluid = 1.0 if drag and water else 0.0  # no drag: none of the fluid's forces
    rho_f, diameter = catheter.fluid_density, catheter.tube.outer_diameter
    quadratic_normal = fluid * 0.5 * rho_f * law.normal_drag_coefficient * diameter * node_length
    quadratic_tangential = fluid * 0.5 * rho_f * law.tangential_drag_coefficient * math.pi * diameter * node_length
    linear_normal = fluid * law.viscous_drag_coefficient * law.fluid_viscosity * node_length

    class CatheterLoads(ea.NoForces):
        """Weight, the coil couples and the fluid's drag (the module docstring)."""

        def apply_forces(self, system, time=0.0) -> None:
            v = system.velocity_collection  # (3, n+1)
            t_el = system.tangents  # (3, n)
            t_node = np.empty_like(v)
            t_node[:, 1:-1] = t_el[:, 1:] + t_el[:, :-1]
            t_node[:, 0], t_node[:, -1] = t_el[:, 0], t_el[:, -1]
            t_node /= np.linalg.norm(t_node, axis=0)
            v_t_scalar = np.einsum("ij,ij->j", v, t_node)
            v_t = t_node * v_t_scalar
            v_n = v - v_t
            speed_n = np.linalg.norm(v_n, axis=0)
            drag_force = -(quadratic_normal * speed_n + linear_normal) * v_n
            drag_force -= (quadratic_tangential * np.abs(v_t_scalar) + 0.5 * linear_normal) * v_t
            system.external_forces[:] += weight_nodes + drag_force

        def apply_torques(self, system, time=0.0) -> None:
            Q = system.director_collection  # (3, 3, n): rows the material axes, base frame
            b_local = np.einsum("ijk,j->ik", Q, b_base)  # (3, n)
            mu_local = mu_sets.T @ couple_elements  # (3, n): each element's share of the moments
            system.external_torques[:] += np.cross(mu_local, b_local, axis=0)

    class Simulation(ea.BaseSystemCollection, ea.Constraints, ea.Forcing):
        pass

    sim = Simulation()
    rod = ea.CosseratRod.straight_rod(
        elements,
        np.zeros(3),
        np.array([0.0, 0.0, 1.0]),
        np.array([1.0, 0.0, 0.0]),
        length,
        rod_p.radius,
        rod_p.density,
        youngs_modulus=rod_p.youngs_modulus,
        shear_modulus=rod_p.shear_modulus,
    )
    rod.mass[:] += set_mass_nodes
    # Start stretched by the weight's tension (T(s) / EA) so that the straight rest is an equilibrium.
    tension_elements = np.cumsum(weight_nodes[2, ::-1])[::-1][1:]  # N, across each element
    ea_stiffness = rod_p.youngs_modulus * math.pi * rod_p.radius**2
    stretch = np.concatenate([[0.0], np.cumsum(dl * tension_elements / ea_stiffness)])
    rod.position_collection[2, :] += stretch
    sim.append(rod)
    sim.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,), constrained_director_idx=(0,))
    sim.add_forcing_to(rod).using(CatheterLoads)
    sim.finalize()
    stepper = ea.PositionVerlet()
    per_sample = max(1, round(sample_interval / dt))
    samples = math.floor(duration / (per_sample * dt) + 1e-9)
    times = [0.0]
    tips = [rod.position_collection[:, -1].copy()]
    t = 0.0
    finite = True
    start, cpu_start = time.perf_counter(), time.process_time()
    for k in range(1, samples + 1):
        for _ in range(per_sample):
            t = stepper.step(sim, t, dt)
        tip = rod.position_collection[:, -1].copy()
        if not np.all(np.isfinite(tip)):
            finite = False
            break
        times.append(k * per_sample * dt)
        tips.append(tip)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    message = (
        f"PyElastica {elements} elements, dt {dt:.3g} s: {times[-1]:.3g} s simulated in {wall:.1f} s wall"
        if finite
        else f"PyElastica {elements} elements, dt {dt:.3g} s: blew up at t = {t:.4g} s"
    )
    return StepResponse(np.array(times), np.array(tips), elements, dt, wall, cpu, finite, message)
