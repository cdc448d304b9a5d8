"""Where race maps live (``paths.data_dir``/``maps``) and how a name finds its file."""

from __future__ import annotations

from pathlib import Path

from carctl.config import Config
from carctl.maps.mapfile import SUFFIX, load_map
from carctl.pipeline.race.driver import RaceDriver

MAPS_DIR = "maps"


def maps_dir(config: Config) -> Path:
    return config.paths.under(MAPS_DIR)


def resolve_map(spec: str, config: Config) -> Path:
    """A path as given, or a name under the maps folder (``.npz`` added)."""
    path = Path(spec).expanduser()
    if path.exists() or "/" in spec:
        return path
    name = spec if spec.endswith(SUFFIX) else spec + SUFFIX
    return maps_dir(config) / name


def loaded_driver(spec: str, config: Config) -> RaceDriver:
    """The race driver on a saved map (``--map``): no mapping lap, it starts by
    relocalising where the map's mapping began."""
    race_map = load_map(resolve_map(spec, config))
    return RaceDriver(config.car, race_map, mount_x=config.lidar.mount_x, sim=config.sim)
