"""Parameter tuning: Optuna searches the live-parameter schema on simulated laps, Dask
spreads the trials over worker processes or machines.

The pure parts (:mod:`space`, :mod:`objective`, :mod:`report`, :mod:`clearance`) know
nothing of Optuna or Dask; :mod:`runs` drives the simulator, :mod:`engine` is the glue.
"""
