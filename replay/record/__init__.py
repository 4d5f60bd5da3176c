"""The Rerun recording of a run: its layout (`layout`), where it goes (`stream`) and the
observer that records each stage's results (`recorder`)."""
from .recorder import GrowingLinks, Recorder, encode_image
from .stream import RecordingStream

__all__ = ["GrowingLinks", "Recorder", "RecordingStream", "encode_image"]
