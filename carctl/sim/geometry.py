"""The closed-polyline helpers, now in :mod:`carctl.pipeline.geometry` (the race driver on
the car needs them too); kept here so the simulator's imports stay as they were."""

from carctl.pipeline.geometry import (
    NearestPolyline,
    arc_length,
    close_loop,
    curvature,
    densify,
    loop_length,
    point_segment_distance,
    polyline_segments,
    resample_loop,
    signed_area,
    simplify,
    smooth_loop,
    tangents,
)

__all__ = [
    "NearestPolyline",
    "arc_length",
    "close_loop",
    "curvature",
    "densify",
    "loop_length",
    "point_segment_distance",
    "polyline_segments",
    "resample_loop",
    "signed_area",
    "simplify",
    "smooth_loop",
    "tangents",
]
