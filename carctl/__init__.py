"""carctl: software of an autonomous F1/10 race car, with a simulator that runs the same stack."""

__version__ = "0.1.0"
