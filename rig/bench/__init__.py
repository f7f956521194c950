"""Benchmarks behind `rig bench NAME`: one module per benchmark, each with `add_bench_arguments(parser)`.
They print measured figures (with the machine's own floor where speed is the point) and write
docs/BENCHMARKS.md; nothing here is imported by the commands that collect or learn."""
