"""The MLflow record: the store and its faults, a run and a sweep's parent run, their metrics and artifacts, what the
UI opens on, and the deadline on every call to a tracking server."""
