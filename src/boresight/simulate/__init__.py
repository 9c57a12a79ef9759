"""Simulated scenarios built on the full model, so the truth is honest: paper-sec4, the flight-test replica."""

from boresight.simulate.oblique import demo_camera, point_gimbal

__all__ = ["demo_camera", "point_gimbal"]
