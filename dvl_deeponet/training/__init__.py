"""One job of the run command: build a run's parts from its config, train (one seed, or several as one model),
select on validation, test, and the Lightning pieces that do it."""
