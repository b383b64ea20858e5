"""The vehicles: Girona 500 + Bravo 7 model, the simulated tank and camera, the agent process."""
