"""`mrc bench`: benchmarks of the real system, each with a baseline measured in the same run."""
