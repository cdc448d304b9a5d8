"""Learned drivers as the car runs them: features, the numpy MLP and the shipped models.

Training lives in :mod:`carctl.learn`; this package is what a trained model needs at run
time, so the car's pipeline never imports the simulator the training runs in.
"""
