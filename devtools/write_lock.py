"""Print the lock: the exact versions installed in this environment, as pip constraints.

`make lock` runs it inside a throwaway venv that has just installed the project with its test
and dask extras at the newest releases, so the lock holds the runtime dependencies, the test and
lint tools, the dask extra, and the build tools (pip, setuptools, wheel) that install them.
The project itself is left out: it is installed from the working tree.
"""
from __future__ import annotations

import datetime
import platform
import subprocess
import sys

PROJECT = "survey-replay"


def locked_lines() -> list[str]:
    """`pip freeze --all` of this interpreter, without the project and without editable lines."""
    out = subprocess.run([sys.executable, "-m", "pip", "freeze", "--all", "--exclude", PROJECT],
                         check=True, capture_output=True, text=True).stdout
    lines = [line.strip() for line in out.splitlines()]
    return sorted((line for line in lines if line and "==" in line and not line.startswith(("-e", "#"))),
                  key=str.lower)


def main() -> int:
    today = datetime.date.today().isoformat()
    print(f"# survey-replay lock, written {today} by `make lock` on Python {platform.python_version()} "
          f"({platform.machine()}, {platform.system()}).")
    print("# Installed as pip constraints by `make demo`, `make test` and .ci/run; refresh it on purpose with")
    print("# `make lock`, then run `make test`. pyproject.toml keeps the compatible ranges for users.")
    for line in locked_lines():
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
