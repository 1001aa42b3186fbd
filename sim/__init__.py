"""Client-side simulator: highD-format data, replay world, ego dynamics and control."""
