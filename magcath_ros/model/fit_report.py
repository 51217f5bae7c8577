"""The report of a fit (YAML): every fitted value with its uncertainty, and each session's
catheter as the fit left it, so that ``magcath evaluate --fit-report`` can rebuild it.

Layout (SI units)::

    groups: [modulus, sections, rest-curvature]
    youngs_modulus: {value, std, interval_95, identifiable, ...}   # if fitted
    stiffness_factors: {proximal: 3.3, distal: 3.3}                # if fitted, per coil set
    parameters: {stiffness_factor: {value, std, ...}}              # the shared parameters
    sessions:
      case_1a:
        tip_force: [fx, fy, fz]                                    # N, base frame
        rest_curvature: [{from, to, curvature}]                    # if fitted, 1/m
        parameters: {...}                                          # the session's own
        used_steps: [...]
        held_out_steps: [...]

A report written before sections and rest curvature were fitted (``youngs_modulus`` and
per-session ``tip_force`` only) reads the same way.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from magcath_ros.model.catheter import Catheter, CurvaturePiece

_SI_UNITS = {"MPa": "Pa", "mN": "N", "": "1"}  # the printed unit -> the SI unit the report uses


def parameter_entry(p: Any) -> dict[str, Any]:
    """One :class:`~magcath_ros.model.fit_uncertainty.Parameter` as plain YAML."""
    return {
        "value": float(p.value),
        "std": float(p.std),
        "interval_95": [float(p.low), float(p.high)],
        "identifiable": bool(p.identifiable),
        "unit": _SI_UNITS.get(p.unit, p.unit),
        "std_noise": float(p.std_noise),
        "bias": float(p.bias),
        "std_plain": float(p.std_plain),
        "std_robust": float(p.std_robust),
    }


def report_document(result: Any) -> dict[str, Any]:
    """The report of a :class:`~magcath_ros.model.calibration.FitResult` (module docstring)."""
    params = {p.name: p for p in result.parameters}
    sessions = list(result.catheters)
    doc: dict[str, Any] = {"groups": list(result.groups)}
    if result.youngs_modulus is not None:
        doc["youngs_modulus"] = parameter_entry(result.youngs_modulus)
    if "sections" in result.groups and result.shared is not None:
        doc["stiffness_factors"] = {s.name: float(s.stiffness_factor) for s in result.shared.coil_sets if s.length > 0}
    doc["parameters"] = {
        k: parameter_entry(p) for k, p in params.items() if not k.endswith("]") and k != "youngs_modulus"
    }
    doc["sessions"] = {}
    for name in sessions:
        catheter = result.catheters[name]
        entry: dict[str, Any] = {"tip_force": [float(v) for v in catheter.tip_force]}
        if "rest-curvature" in result.groups:
            entry["rest_curvature"] = [
                {"from": p.start, "to": p.end, "curvature": list(p.curvature)} for p in catheter.rest_curvature
            ]
        entry["parameters"] = {k: parameter_entry(p) for k, p in params.items() if k.endswith(f"[{name}]")}
        entry["used_steps"] = list(result.used[name])
        entry["held_out_steps"] = list(result.held_out[name])
        doc["sessions"][name] = entry
    return doc


@dataclass(frozen=True)
class FitReport:
    """What a report says about each session's catheter (SI); ``None``: the catheter's own."""

    youngs_modulus: float | None
    stiffness_factors: Mapping[str, float]
    tip_forces: Mapping[str, tuple[float, float, float]]
    rest_curvatures: Mapping[str, tuple[CurvaturePiece, ...]]

    @property
    def sessions(self) -> list[str]:
        return sorted(self.tip_forces)

    def catheter(self, base: Catheter, session: str) -> Catheter:
        """``base`` with the report's values for ``session``; ``ValueError`` if the report does
        not know the session or names a coil set ``base`` does not have."""
        if session not in self.tip_forces:
            raise ValueError(f"the fit report has no entry for session {session!r} (it has {self.sessions})")
        unknown = set(self.stiffness_factors) - {s.name for s in base.coil_sets}
        if unknown:
            raise ValueError(f"the fit report names coil sets {sorted(unknown)} that the catheter does not have")
        tube = base.tube
        if self.youngs_modulus is not None:
            tube = dataclasses.replace(tube, youngs_modulus=self.youngs_modulus)
        sets = tuple(
            dataclasses.replace(s, stiffness_factor=self.stiffness_factors[s.name])
            if s.name in self.stiffness_factors
            else s
            for s in base.coil_sets
        )
        rest = self.rest_curvatures.get(session, base.rest_curvature)
        return dataclasses.replace(base, tube=tube, coil_sets=sets, tip_force=self.tip_forces[session],
                                   rest_curvature=rest)  # fmt: skip


def read_report(path: str | Path) -> FitReport:
    """Read a report; ``ValueError`` with one line naming the file for anything that is not one
    (a catheter YAML given instead points to its report, ``<stem>.sessions.yaml``)."""
    path = Path(path)
    try:
        with open(path) as stream:
            data = yaml.safe_load(stream)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the fit report: {exc}") from exc
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a `magcath fit` report: not YAML text ({type(exc).__name__})") from None
    if isinstance(data, dict) and "catheter" in data and "sessions" not in data:
        report = path.with_name(f"{path.stem}.sessions.yaml")
        hint = f"; its report is {report}" if report.is_file() else " (the report is <stem>.sessions.yaml)"
        raise ValueError(f"{path}: a catheter YAML (the -o output of `magcath fit`), not a fit report{hint}")
    try:
        modulus = data.get("youngs_modulus")
        sessions = data["sessions"]
        forces = {name: _vector(s["tip_force"]) for name, s in sessions.items()}
        curvatures = {
            name: tuple(CurvaturePiece(float(p["from"]), float(p["to"]), _vector(p["curvature"])) for p in pieces)
            for name, s in sessions.items()
            if (pieces := s.get("rest_curvature"))
        }
        return FitReport(
            youngs_modulus=None if modulus is None else float(modulus["value"]),
            stiffness_factors={str(k): float(v) for k, v in (data.get("stiffness_factors") or {}).items()},
            tip_forces=forces,
            rest_curvatures=curvatures,
        )
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        what = f"no {exc.args[0]!r} entry" if isinstance(exc, KeyError) else f"a malformed entry ({exc})"
        raise ValueError(
            f"{path}: not a `magcath fit` report: {what} (a report has sessions.<name>.tip_force)"
        ) from None


def _vector(values: Any) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in values)
    return (x, y, z)
