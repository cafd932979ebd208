"""Training runtimes: serial (one process) and Ray (local and cluster); only here is ray imported."""
