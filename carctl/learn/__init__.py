"""Learning drivers (docs/learning.md): imitation of WF5 and the Q-learning hybrid.

Training runs on the fast simulator; driving needs only numpy and the shipped weights, so
the car loads a model in milliseconds and never unpickles anything.
"""
