"""replay: everything of survey-replay that touches files, images and the viewer.

The Python API (docs/api.md): `replay.analyse(config, outputs)` analyses a survey log and
writes its outputs, as `survey-replay LOG` does, and returns an `Outcome`; the configuration
classes below say what it analyses and where the results go. They are imported on first use,
so that `import replay` (or `replay.errors`, `replay.sim`) does not load OpenCV and the analysis.
"""
import os
from importlib import import_module
from typing import TYPE_CHECKING, Any

# A hostile JPEG header can claim 32000 x 32000 pixels; OpenCV then allocates and decodes them
# (gigabytes, tens of seconds). Its limit is read once, when its codecs first run, so it is set
# before anything here imports cv2: 64 Mpx, far above any survey camera's frame.
os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", str(1 << 26))

__version__ = "0.5.0"

if TYPE_CHECKING:
    from .analysis.config import AnalysisConfig, CameraConfig, ModelConfig, OutputConfig
    from .analysis.implementations import StageImplementations
    from .analysis.observers import Observer
    from .analysis.results import Analysis
    from .analysis.stage_names import Stage
    from .api import Outcome, analyse
    from .errors import ConfigError, SurveyReplayError
    from .logs.selection import TopicSelection

#: Public name -> the module that defines it.
_EXPORTS = {
    "analyse": ".api", "Outcome": ".api",
    "AnalysisConfig": ".analysis.config", "OutputConfig": ".analysis.config",
    "CameraConfig": ".analysis.config", "ModelConfig": ".analysis.config",
    "TopicSelection": ".logs.selection",
    "StageImplementations": ".analysis.implementations", "Stage": ".analysis.stage_names",
    "Observer": ".analysis.observers", "Analysis": ".analysis.results",
    "ConfigError": ".errors", "SurveyReplayError": ".errors",
}
__all__ = ["Analysis", "AnalysisConfig", "CameraConfig", "ConfigError", "ModelConfig", "Observer", "Outcome",
           "OutputConfig", "Stage", "StageImplementations", "SurveyReplayError", "TopicSelection", "__version__",
           "analyse"]


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'replay' has no attribute {name!r}")
    value = getattr(import_module(_EXPORTS[name], __name__), name)
    globals()[name] = value
    return value
