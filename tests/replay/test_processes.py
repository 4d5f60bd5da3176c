"""replay.processes: when a spawned worker would not re-run the user's main module."""
from __future__ import annotations

import pytest

from replay import processes


@pytest.mark.parametrize(("source", "spec", "safe"), [
    ("import replay\nif __name__ == '__main__':\n    main()\n", None, True),
    ('if __name__ == "__main__":  # run\n    main()\n', None, True),
    ("from replay.analysis import run_analysis\nrun_analysis(config)\n", None, False),
    ("run_analysis(config)\n", "a.module.spec", True),         # python -m: imported as __mp_main__
])
def test_spawn_is_safe_only_from_a_guarded_main(tmp_path, monkeypatch, source, spec, safe):
    import sys
    import types

    script = tmp_path / "script.py"
    script.write_text(source)
    main = types.ModuleType("__main__")
    main.__file__ = str(script)
    main.__spec__ = spec
    monkeypatch.setitem(sys.modules, "__main__", main)
    assert processes.spawn_is_safe() is safe


def test_an_interactive_main_is_safe(monkeypatch):
    import sys
    import types

    monkeypatch.setitem(sys.modules, "__main__", types.ModuleType("__main__"))
    assert processes.spawn_is_safe()
