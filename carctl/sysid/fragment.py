"""The fit as a configuration fragment that ``--config`` accepts: [car], [sim], [sim.tyres].

The sections are complete — the recording's car constants and the base configuration's
simulator with the fitted values in place — so ``carctl sim --config car-fit.toml`` drives
the car that was identified, and the same [car] section on the car makes its commanded
speeds and steering true. Each fitted value carries its uncertainty as a comment. The
text is checked by the configuration's own validation before it is written.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path
from typing import Any

from carctl.config import CarConfig, SimConfig, parse_config
from carctl.files import write_atomically
from carctl.sysid.fit import FitResult
from carctl.sysid.model import PARAMS, Param, configs

WORLD_KEYS = ("plant", "mu_patches", "tyres")  # the world's, not the car's (tyres: own section)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else "nan"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    raise TypeError(f"cannot write {value!r} to TOML")


def _rounded(p: Param, value: float, sigma: float) -> float:
    """The value to as many digits as its uncertainty makes worth keeping (and 2 more)."""
    if not math.isfinite(sigma) or sigma <= 0:
        return float(f"{value:.6g}")
    digits = max(0, 2 - math.floor(math.log10(sigma)))
    return round(value, min(digits, 12))


def _section(
    name: str, values: dict[str, Any], fitted: dict[str, Param], result: FitResult
) -> list[str]:
    lines = [f"[{name}]"]
    for key, value in values.items():
        p = fitted.get(key)
        if p is None:
            lines.append(f"{key} = {_toml_value(value)}")
            continue
        sigma = result.sigma.get(key, math.nan)
        if not result.identified.get(key, False):
            lines.append(f"{key} = {_toml_value(value)}  # kept: not shown by the drive")
            continue
        shown = _rounded(p, float(value), sigma)
        unit = f" {p.unit}" if p.unit else ""
        lines.append(f"{key} = {_toml_value(shown)}  # ± {sigma:.2g}{unit}, fitted")
    return lines


def render_fragment(
    result: FitResult,
    car: CarConfig,
    sim: SimConfig,
    sources: Sequence[Path],
    generated: datetime | None = None,
) -> str:
    """The TOML text; raises ``ValueError`` if the configuration would refuse it."""
    new_car, new_sim = configs(car, sim, result.values)
    by_section: dict[str, dict[str, Param]] = {"car": {}, "sim": {}, "sim.tyres": {}}
    for p in PARAMS:
        by_section[p.section][p.name] = p
    stamp = (generated or datetime.now()).strftime("%Y-%m-%d %H:%M")
    head = [
        f"# carctl sysid, {stamp}: fitted to {', '.join(str(s) for s in sources)}",
        f"# ({result.segments} segments; residual RMS: position "
        f"{result.residual_rms['position_m'] * 100:.1f} cm, wheel speed "
        f"{result.residual_rms['speed_mps']:.3f} m/s). Use with --config; ± is one standard",
        "# deviation. Other sections are the defaults: merge into your own configuration.",
        "",
    ]
    sim_values = {k: v for k, v in new_sim.model_dump().items() if k not in WORLD_KEYS}
    body = [
        *_section("car", new_car.model_dump(), by_section["car"], result),
        "",
        *_section("sim", sim_values, by_section["sim"], result),
        "",
        *_section("sim.tyres", new_sim.tyres.model_dump(), by_section["sim.tyres"], result),
    ]
    text = "\n".join(head + body) + "\n"
    try:
        parse_config(tomllib.loads(text), "the fitted fragment")
    except Exception as exc:
        raise ValueError(f"the fit gave a configuration that does not validate: {exc}") from exc
    return text


def write_fragment(path: Path, text: str) -> None:
    write_atomically(path, text)
