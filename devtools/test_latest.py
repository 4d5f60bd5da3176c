"""`make test-latest`: the suite in a throwaway venv with the newest releases, and what broke.

It installs the project with its test and dask extras without the lock, lists every package whose
version differs from the lock, then runs the lint and the tests as `make test` does and ends
with one line per check. It is the early warning that the next `make lock` needs work; it is
not part of CI, where the lock is what gets installed.
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements-lock.txt"


def pinned(text: str) -> dict[str, str]:
    """name (lower case, '-' for '_') -> version, of `name==version` lines."""
    out = {}
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if "==" in line:
            name, version = line.split("==", 1)
            out[name.strip().lower().replace("_", "-")] = version.strip()
    return out


def run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    print("$", " ".join(cmd), flush=True)
    return subprocess.run(cmd, cwd=ROOT, **kw)


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="survey-replay-latest-") as tmp:
        venv = Path(tmp) / "venv"
        py = str(venv / "bin" / "python")
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        run([py, "-m", "pip", "install", "-q", "--upgrade", "pip", "setuptools", "wheel"], check=True)
        run([py, "-m", "pip", "install", "-q", "--upgrade", "-e", ".[test]"], check=True)
        newest = pinned(run([py, "-m", "pip", "freeze", "--all"], capture_output=True, text=True).stdout)
        locked = pinned(LOCK.read_text()) if LOCK.exists() else {}
        moved = sorted((n, locked.get(n, "-"), v) for n, v in newest.items() if locked.get(n) != v)
        print(f"\n{len(moved)} package(s) differ from {LOCK.name}:")
        for name, old, new in moved:
            print(f"  {name:32s} {old:>14s} -> {new}")
        bin_ = venv / "bin"
        checks = {
            "ruff": [str(bin_ / "ruff"), "check", "crlb", "replay", "tests", "benchmarks", "devtools"],
            "mypy": [str(bin_ / "mypy")],
            "pytest": [py, "-m", "pytest", "-q", "-p", "no:cacheprovider"],
        }
        results = {}
        for name, cmd in checks.items():
            proc = run(cmd, capture_output=True, text=True)
            tail = [line for line in (proc.stdout + proc.stderr).splitlines() if line.strip()]
            print("\n".join(tail[-40:]))
            results[name] = (proc.returncode, tail[-1] if tail else "")
        print("\nWith the newest releases:")
        for name, (rc, last) in results.items():
            print(f"  {name:6s} {'ok' if rc == 0 else 'BROKE'}: {last}")
        return 0 if all(rc == 0 for rc, _ in results.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
