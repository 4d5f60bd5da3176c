"""Where a document's numbers come from: the survey-replay version, the Python and library
versions that shape them, and the configuration they were computed with (the `provenance`
block of the report, the design JSON and campaign.json; docs/report.md). Someone rerunning
last year's analysis reads here what ran, and why the numbers may differ."""
from __future__ import annotations

import platform
from collections.abc import Iterable, Mapping
from importlib import metadata
from typing import Any

from .plain_json import plain_json

TOOL = "survey-replay"

#: The libraries whose versions can change the numbers, each with the distributions that
#: provide it (the first one installed counts). OpenCV is read from the module itself
#: (`cv2.__version__`), as the analysis loads it; see `library_versions`.
DISTRIBUTIONS: dict[str, tuple[str, ...]] = {
    "numpy": ("numpy",), "scipy": ("scipy",), "rerun-sdk": ("rerun-sdk",),
    "faiss": ("faiss-cpu", "faiss-gpu", "faiss"), "pymetis": ("pymetis",), "matplotlib": ("matplotlib",),
    "mcap": ("mcap",), "rosbags": ("rosbags",),
}
#: What an analysis of a log uses: features and registration (OpenCV, faiss), the bounds
#: (numpy, scipy, pymetis), the logs' readers, the recording and the pictures.
ANALYSIS_LIBRARIES = ("numpy", "scipy", "opencv", "rerun-sdk", "faiss", "pymetis", "matplotlib", "mcap",
                      "rosbags")
#: What the design tool uses: the bounds of planned surveys and their picture (no image, no log).
DESIGN_LIBRARIES = ("numpy", "scipy", "pymetis", "matplotlib")


def tool_version() -> str:
    """The installed survey-replay distribution's version; the package's own `__version__`
    when it runs from a source tree that is not installed."""
    try:
        return metadata.version(TOOL)
    except metadata.PackageNotFoundError:
        from .. import __version__

        return __version__


def distribution_version(names: Iterable[str]) -> str | None:
    """The version of the first of these distributions that is installed (None: none is)."""
    for name in names:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return None


def library_versions(libraries: Iterable[str] = ANALYSIS_LIBRARIES) -> dict[str, str | None]:
    """{library: version} (None where it is not installed). "opencv" is `cv2.__version__`."""
    out: dict[str, str | None] = {}
    for lib in libraries:
        if lib == "opencv":
            try:
                import cv2
            except ImportError:
                out[lib] = None
            else:
                out[lib] = str(cv2.__version__)
        else:
            out[lib] = distribution_version(DISTRIBUTIONS[lib])
    return out


def provenance(configuration: Mapping[str, Any] | None,
               libraries: Iterable[str] = ANALYSIS_LIBRARIES) -> dict[str, Any]:
    """The `provenance` block: `tool` {`name`, `version`}, `python` (its version), `libraries`
    {name: version} and `configuration` (plain JSON; None when the document has none)."""
    return {"tool": {"name": TOOL, "version": tool_version()}, "python": platform.python_version(),
            "libraries": library_versions(libraries),
            "configuration": None if configuration is None else plain_json(configuration)}
