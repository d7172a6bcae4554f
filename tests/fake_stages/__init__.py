"""Stage modules for the pipeline runner's tests, imported by dotted key in worker processes."""
