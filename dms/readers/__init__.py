"""Frame readers: plain iterators of ``(timestamp_s, image)`` that a :class:`dms.sources.FrameSource` runs in its
decode thread. One module per kind of input: :mod:`~dms.readers.video` (a file through OpenCV's FFmpeg backend,
container timestamps), :mod:`~dms.readers.images` (a folder of images at a nominal rate),
:mod:`~dms.readers.camera` (a device, capture clock); :mod:`~dms.readers.base` is the interface they share and
:mod:`~dms.readers.capture` the OpenCV boundary (the capture protocol tests fake, conversion to BGR).
"""

import os

# FFmpeg's own log lines ("moov atom not found", decode errors of a truncated file) would break the
# one-line error contract; a source reports such problems itself. Only a default: the user's setting wins,
# and it takes effect only if OpenCV's FFmpeg backend was not initialised before this import.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
