"""filtered_native_stderr: codec warnings written below Python are dropped, other lines pass,
and a stream taken from sys.stderr inside the block still works after it."""
from __future__ import annotations

import logging
import os
import sys

from replay.output.native_stderr import filtered_native_stderr


def test_codec_warnings_are_dropped_and_other_lines_pass(capfd):
    with filtered_native_stderr():
        os.write(2, b"Corrupt JPEG data: 12 extraneous bytes before marker 0xd9\n")
        os.write(2, b"a line from a C library\n")
    assert capfd.readouterr().err == "a line from a C library\n"


def test_a_handler_made_inside_the_block_still_writes_after_it(capfd):
    """A library imported inside the block (dask's logging, say) keeps the sys.stderr of then:
    writing to it afterwards must reach the real stderr, not raise on a closed file."""
    with filtered_native_stderr():
        handler = logging.StreamHandler()          # holds the block's sys.stderr
    assert handler.stream is not sys.stderr
    handler.stream.write("after the block\n")
    handler.flush()
    assert "after the block" in capfd.readouterr().err
