"""Development tooling: the lock, the newest-releases check, fuzzing. Not installed with the package."""
