"""Race maps from the simulator: a mapping lap in fast mode, maps of a track's true walls,
and how far a map's walls are from the truth (tests, benchmarks, ``carctl map save``)."""

from __future__ import annotations

from datetime import datetime

import numpy as np

from carctl.config import Config
from carctl.errors import UsageError
from carctl.messages import FloatArray
from carctl.params import ParamStore
from carctl.pipeline import geometry as geo
from carctl.pipeline.race import se2
from carctl.pipeline.race.driver import RaceDriver
from carctl.pipeline.race.gridmap import MIN_HITS, Occupancy
from carctl.pipeline.race.raceline import Corridor
from carctl.pipeline.race.racemap import RaceMap
from carctl.sim.track import Track, load_track
from carctl.sim.world import World
from carctl.stack.fast import FastStack


def map_lap(track_spec: str, config: Config, seed: int, mu: float | None) -> RaceMap:
    """Drive the race driver's mapping lap in the fast simulator (the car's whole stack,
    supervisor included) until its map is built."""
    track = load_track(track_spec)
    world = World(track, config, mu=mu, seed=seed)
    store = ParamStore()
    store.set("general.driver", "race")
    driver = RaceDriver(config.car, mount_x=config.lidar.mount_x, sim=config.sim)
    stack = FastStack(world, config, store, driver=driver)
    session = stack.session(3, track_name=track.name)
    while not session.done and driver.race_map is None:
        session.step()
    if driver.race_map is None:
        raise UsageError("--track", track_spec, f"no map: the mapping run ended ({session.ended})")
    meta = dict(driver.race_map.meta)
    meta.update(track=track.name, seed=seed, created=datetime.now().isoformat(timespec="seconds"))
    m = driver.race_map
    return RaceMap(m.occupancy, m.corridor, m.path, m.start, meta)


def track_map(track: Track, origin: FloatArray) -> RaceMap:
    """A race map of a simulator track's true walls, in the frame of the LiDAR pose
    ``origin`` (as a mapping lap started there would make it): for tests and benchmarks."""
    inv = se2.inverse(origin)
    walls = np.vstack([geo.densify(track.left_wall, 0.02), geo.densify(track.right_wall, 0.02)])
    pts = se2.transform(inv, walls)
    occ = Occupancy.from_points(np.vstack([pts] * MIN_HITS))
    center = se2.transform(inv, track.centerline)
    corridor = Corridor(center, track.width_left, track.width_right)
    return RaceMap(occ, corridor, center, se2.pose(0.0, 0.0, 0.0), {"track": track.name})


def wall_rms(race_map: RaceMap, track: Track, origin: FloatArray) -> float:
    """RMS distance (m) of the map's wall points, placed by ``origin`` (the LiDAR's pose at
    the start of mapping, in the track's frame), to the track's true walls."""
    pts = se2.transform(origin, race_map.wall_points())
    d = geo.point_segment_distance(pts, track.wall_segments)
    return float(np.sqrt(np.mean(d * d)))
