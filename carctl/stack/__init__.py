"""Assembling the car: one builder for every mode (car, simulator, replay, bench, learning)."""
