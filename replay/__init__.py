"""replay: everything of survey-replay that touches files, images and the viewer."""
__version__ = "0.1.0"
