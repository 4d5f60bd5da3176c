"""replay: everything of survey-replay that touches files, images and the viewer."""
import os

# A hostile JPEG header can claim 32000 x 32000 pixels; OpenCV then allocates and decodes them
# (gigabytes, tens of seconds). Its limit is read once, when its codecs first run, so it is set
# before anything here imports cv2: 64 Mpx, far above any survey camera's frame.
os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", str(1 << 26))

__version__ = "0.1.0"
