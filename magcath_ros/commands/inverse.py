"""``magcath inverse``: the coil currents that put the tip on a target (no ROS).

Damped least squares on the forward model (Liu et al. 2017), see
:mod:`magcath_ros.model.inverse`. Exit codes: 0 reached, 1 closest or failed,
2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from magcath_ros.commands.solve import add_model_arguments, vector3
from magcath_ros.model import DeflectionModel, InverseSolver, load_catheter


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_model_arguments(parser)
    parser.add_argument("--target", type=vector3, required=True, help="target tip x,y,z (m, base frame)")
    parser.add_argument("--direction", type=vector3, help="target tip axis x,y,z (base frame; normalised)")
    parser.add_argument("--field", type=vector3, default=(-3.0, 0.0, 0.0), help="field x,y,z in T (default -3,0,0)")
    parser.add_argument("--tolerance", type=float, default=1e-5, help="position tolerance (m)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args: argparse.Namespace, ros_args: list[str]) -> int:
    try:
        model = DeflectionModel(load_catheter(args.config), segments=args.segments, scheme=args.scheme)
        inverse = InverseSolver(model, tolerance=args.tolerance)
        result = inverse.solve(args.target, args.field, target_direction=args.direction)
    except (ValueError, OSError) as exc:
        print(f"magcath inverse: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print(f"status: {result.status} ({result.reason})")
        for name, current in result.currents.items():
            print(f"  {name:18s} {current * 1e3:9.3f} mA")
        tip = result.tip_position
        print(f"tip: {tip[0]:.6f}, {tip[1]:.6f}, {tip[2]:.6f} m; error {result.position_error * 1e3:.4f} mm")
        if result.direction_error is not None:
            print(f"direction error: {np.degrees(result.direction_error):.3f} deg")
        print(
            f"iterations: {result.iterations}, forward solves: {result.forward_solves}, "
            f"time: {result.solve_time * 1e3:.1f} ms"
        )
    return 0 if result.status == "reached" else 1
