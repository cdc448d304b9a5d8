"""The one feature extraction shared by training and driving.

A model is only as good as the agreement between the features it was trained on and the
ones it sees on the car, so both paths call :func:`extract` with the :class:`FeatureSpec`
stored next to the weights.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from functools import lru_cache
from typing import Any

import numpy as np
import numpy.typing as npt

from carctl.messages import FloatArray, Scan

IntArray = npt.NDArray[np.intp]


@dataclass(frozen=True)
class FeatureSpec:
    """Subsampled ranges across a field of view, plus the speed, all scaled to about 0..1.

    Each range feature is the mean over ``2 * window + 1`` neighbouring beams, so one noisy
    or missing return does not flip a decision. The beams are spread evenly over
    ``fov_deg`` unless ``angles_deg`` places them: an even count spread evenly has no beam
    straight ahead, and on a 1.5 m wide track a beam 10 degrees off the axis meets the side
    wall 4 m ahead on every straight, so it cannot tell a straight from a braking zone.
    """

    n_ranges: int = 8
    fov_deg: float = 210.0
    window: int = 2
    range_clip: float = 10.0
    speed_scale: float = 10.0
    angles_deg: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.angles_deg and len(self.angles_deg) != self.n_ranges:
            raise ValueError(
                f"angles_deg has {len(self.angles_deg)} angles for n_ranges={self.n_ranges}"
            )

    @property
    def size(self) -> int:
        return self.n_ranges + 1

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        if self.angles_deg:
            data["angles_deg"] = list(self.angles_deg)
        else:
            del data["angles_deg"]  # evenly spread: the files written before angles existed
        return data

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> FeatureSpec:
        return cls(
            n_ranges=int(data["n_ranges"]),
            fov_deg=float(data["fov_deg"]),
            window=int(data["window"]),
            range_clip=float(data["range_clip"]),
            speed_scale=float(data["speed_scale"]),
            angles_deg=tuple(float(a) for a in data.get("angles_deg", ())),
        )


@lru_cache(maxsize=32)
def beam_windows(
    spec: FeatureSpec, n_beams: int, angle_min: float, angle_increment: float
) -> IntArray:
    """Beam indices (n_ranges x window) for one scan geometry; cached, the car's never changes."""
    if spec.angles_deg:
        centres = np.radians(np.asarray(spec.angles_deg, dtype=np.float64))
    else:
        half = math.radians(spec.fov_deg) / 2.0
        centres = np.linspace(-half, half, spec.n_ranges) if spec.n_ranges > 1 else np.zeros(1)
    k = np.rint((centres - angle_min) / angle_increment).astype(np.intp)
    offsets = np.arange(-spec.window, spec.window + 1, dtype=np.intp)
    idx: IntArray = np.clip(k[:, None] + offsets[None, :], 0, n_beams - 1)
    return idx


def extract(scan: Scan, speed: float, spec: FeatureSpec) -> FloatArray:
    """Feature vector of one scan and the car's commanded speed (float64, ``spec.size``)."""
    idx = beam_windows(spec, scan.ranges.shape[0], scan.angle_min, scan.angle_increment)
    r = scan.ranges[idx]
    # inf (no echo) means far away; nan (corrupt) carries no information: also "far".
    r = np.where(np.isfinite(r), np.minimum(r, spec.range_clip), spec.range_clip)
    out = np.empty(spec.size, dtype=np.float64)
    out[:-1] = r.mean(axis=1) / spec.range_clip
    out[-1] = max(0.0, speed) / spec.speed_scale
    return out
