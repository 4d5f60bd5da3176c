"""Fuzzing survey-replay with hostile logs: seeded mutants of a log (`mutants`, built from
`records`, `byte_level`, `value_plan`, `value_edits`, `value_level` and `sinks`) and the capped
runs of the tool on them that classify what happened (`harness`). Development tooling: used by
benchmarks/fuzz_logs.py and tests/devtools/fuzz, not installed with the package."""
