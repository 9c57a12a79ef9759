"""Simulated scenarios built on the inverse model (ground → pixel), so the truth is honest."""

from boresight.simulate.oblique import ObliqueScenario, correction_table, oblique_scenario, point_gimbal

__all__ = ["ObliqueScenario", "correction_table", "oblique_scenario", "point_gimbal"]
