"""Training RecSM: schedule, temporal-context simulation, data sampling, the training loop."""
