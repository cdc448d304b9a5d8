"""System identification: the simulator's car constants fitted to recorded drives."""
