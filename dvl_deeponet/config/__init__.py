"""What a run is made of before anything runs: the config groups' types, the run-level checks, a run's spec, and a
logged config read back as data."""
