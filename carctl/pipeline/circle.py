"""Robust algebraic circle fit (the "Hyper" fit of Al-Sharadqah & Chernov, 2009).

Walls are arcs seen from one side, where geometric fits converge slowly and the plain
Kasa fit shrinks radii. Hyper is non-iterative over the points (a few moments plus a
Newton solve of a cubic on scalars) and has no essential bias. Straight walls make the
problem degenerate; they come back as a huge-radius circle whose centre lies on the far
side of the wall from the car, so later stages never see NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from carctl.messages import FloatArray

HUGE_RADIUS = 1.0e4
"""Radius reported for a straight wall: corner speed and curvature are then negligible."""

MIN_POINTS = 3
"""A circle needs three points; fewer make the wall unknown."""


@dataclass(frozen=True)
class Circle:
    """A wall model in the car frame; ``valid`` is False when too few points backed it."""

    cx: float
    cy: float
    r: float
    valid: bool = True

    def closest_point(self, px: float, py: float) -> tuple[float, float]:
        """The point of the circle nearest to (px, py)."""
        dx, dy = px - self.cx, py - self.cy
        d = math.hypot(dx, dy)
        if d < 1e-12:
            return self.cx + self.r, self.cy
        k = self.r / d
        return self.cx + dx * k, self.cy + dy * k

    def distance(self, px: float, py: float) -> float:
        """Distance from (px, py) to the circle line (not its disc)."""
        return abs(math.hypot(px - self.cx, py - self.cy) - self.r)

    def as_dict(self) -> dict[str, float]:
        return {"cx": self.cx, "cy": self.cy, "r": self.r}


INVALID_CIRCLE = Circle(0.0, 0.0, HUGE_RADIUS, valid=False)


def _line_fallback(mx: float, my: float, sxx: float, syy: float, sxy: float) -> Circle:
    """A straight wall: principal axis through the centroid, centre far behind the wall.

    ``sxx``, ``syy``, ``sxy`` are the sums of the centred coordinates' products, which the
    fit has already computed.
    """
    theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    nx, ny = -math.sin(theta), math.cos(theta)
    if nx * (0.0 - mx) + ny * (0.0 - my) > 0.0:  # normal must point away from the car
        nx, ny = -nx, -ny
    return Circle(mx + nx * HUGE_RADIUS, my + ny * HUGE_RADIUS, HUGE_RADIUS)


def fit_circle(x: FloatArray, y: FloatArray, min_points: int = MIN_POINTS) -> Circle:
    """Hyper fit of a circle to the points; invalid below ``min_points``, huge if straight."""
    n = int(x.shape[0])
    if n < max(3, min_points):
        return INVALID_CIRCLE
    # sum / n is what mean() computes, and ``a.dot(b)`` what ``a @ b`` does, without their
    # per-call overhead (a scan fits a dozen circles to a few dozen points each, where
    # that overhead is most of the cost).
    mx, my = float(x.sum()) / n, float(y.sum()) / n
    xi, yi = x - mx, y - my
    zi = xi * xi + yi * yi
    sxx, syy, sxy = float(xi.dot(xi)), float(yi.dot(yi)), float(xi.dot(yi))
    mxx = sxx / n
    myy = syy / n
    mxy = sxy / n
    mxz = float(xi.dot(zi)) / n
    myz = float(yi.dot(zi)) / n
    mzz = float(zi.dot(zi)) / n
    mz = mxx + myy
    if mz < 1e-12:  # all points coincide
        return Circle(mx, my, HUGE_RADIUS, valid=False)
    cov_xy = mxx * myy - mxy * mxy
    var_z = mzz - mz * mz
    a2 = 4.0 * cov_xy - 3.0 * mz * mz - mzz
    a1 = var_z * mz + 4.0 * cov_xy * mz - mxz * mxz - myz * myz
    a0 = mxz * (mxz * myy - myz * mxy) + myz * (myz * mxx - mxz * mxy) - var_z * cov_xy
    # Newton from 0 toward the smallest non-negative root of the characteristic cubic.
    root = 0.0
    value = a0
    for _ in range(30):
        slope = a1 + root * (2.0 * a2 + 12.0 * root * root)
        if slope == 0.0 or not math.isfinite(slope):
            break
        step_to = root - value / slope
        new_value = a0 + step_to * (a1 + step_to * (a2 + 4.0 * step_to * step_to))
        if not math.isfinite(new_value) or abs(new_value) > abs(value):
            break
        done = abs(step_to - root) <= 1e-12 * max(1.0, abs(step_to))
        root, value = step_to, new_value
        if done:
            break
    if root < 0.0:
        root = 0.0
    det = root * root - root * mz + cov_xy
    scale = math.sqrt(mz)
    # Relative to the spread of the points, a tiny determinant means (nearly) collinear.
    if abs(det) < 1e-9 * scale**4:
        return _line_fallback(mx, my, sxx, syy, sxy)
    ux = (mxz * (myy - root) - myz * mxy) / (2.0 * det)
    uy = (myz * (mxx - root) - mxz * mxy) / (2.0 * det)
    r2 = ux * ux + uy * uy + mz - 2.0 * root
    if not (math.isfinite(ux) and math.isfinite(uy) and r2 > 0.0):
        return _line_fallback(mx, my, sxx, syy, sxy)
    r = math.sqrt(r2)
    if r > HUGE_RADIUS:
        return _line_fallback(mx, my, sxx, syy, sxy)
    return Circle(ux + mx, uy + my, r)
