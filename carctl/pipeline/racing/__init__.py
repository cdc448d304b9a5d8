"""Racing other cars: seeing them (tracking), and following or passing them (behaviour).

A layer on top of a driver (:mod:`carctl.pipeline.racing.layer`): the driver keeps its own
line and speed law, the layer tells it how far to move off its line and how fast it may go.
"""
