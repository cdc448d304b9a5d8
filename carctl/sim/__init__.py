"""The built-in simulator: tracks, vehicle dynamics, LiDAR, lap timing and fake devices."""
