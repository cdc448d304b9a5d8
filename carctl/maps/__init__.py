"""Race maps on disk: the file format (:mod:`carctl.maps.mapfile`) and where maps are kept
(:mod:`carctl.maps.store`). The car loads them too, so nothing here needs the simulator."""
