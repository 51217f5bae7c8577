"""Benchmarks and independent reference solvers for magcath_ros (not part of the installed package)."""
