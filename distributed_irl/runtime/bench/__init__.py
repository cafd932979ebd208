"""The benchmarks behind `distributed-irl bench`: component and training speeds (`speed`), the replay's
ingest rate (`replay`), and faults injected into a local-mode training (`faults`)."""
