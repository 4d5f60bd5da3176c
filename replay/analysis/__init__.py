"""The analysis of one survey log: configuration, stages, results, and the run that chains
them (`run_analysis`). Numbers and domain objects only; sinks live in `replay.output` and
`replay.record`, the command line in `replay.commands`."""
from .config import AnalysisConfig, CameraConfig, ModelConfig, OutputConfig
from .observers import Observer, Observers
from .results import (
    Analysis,
    Camera,
    FlownBounds,
    GroundTruth,
    LogData,
    NodeTexture,
    Replanned,
    ReplannedBounds,
    SlamEstimate,
    Suggestion,
)
from .run import run_analysis
from .timing import StageTimer

__all__ = ["Analysis", "AnalysisConfig", "Camera", "CameraConfig", "FlownBounds", "GroundTruth", "LogData",
           "ModelConfig", "NodeTexture", "Observer", "Observers", "OutputConfig", "Replanned", "ReplannedBounds",
           "SlamEstimate", "StageTimer", "Suggestion", "run_analysis"]
