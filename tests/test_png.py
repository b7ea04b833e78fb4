"""decode_png: the one PNG decoder (label maps, LiDAR images, predictions); every failure a PngError."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from zod_sam_dataset.errors import ZodSamError
from zod_sam_dataset.png import PngError, decode_png


def _pil_png(array: np.ndarray) -> bytes:
    """PNG bytes written by PIL (an encoder independent of the OpenCV decoder under test)."""
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG")
    return buffer.getvalue()


@pytest.mark.parametrize(
    "array",
    [
        np.random.default_rng(0).integers(0, 256, (7, 11, 3), dtype=np.uint8),  # RGB, asymmetric channels
        np.random.default_rng(1).integers(0, 6, (9, 5), dtype=np.uint8),  # a label map
        np.random.default_rng(2).integers(0, 65536, (4, 6), dtype=np.uint16),  # 16-bit instance ids
        np.random.default_rng(3).integers(0, 256, (3, 4, 4), dtype=np.uint8),  # RGBA
    ],
    ids=["rgb", "grey", "uint16", "rgba"],
)
def test_decodes_the_pixels_in_rgb_order(array):
    decoded = decode_png(_pil_png(array))
    assert decoded.dtype == array.dtype
    np.testing.assert_array_equal(decoded, array)
    channels_first = decode_png(_pil_png(array), channels_first=True)
    expected = array[None] if array.ndim == 2 else array.transpose(2, 0, 1)
    assert channels_first.flags.c_contiguous and channels_first.dtype == array.dtype
    np.testing.assert_array_equal(channels_first, expected)


@pytest.mark.parametrize("data", [None, b"", b"not a png at all", _pil_png(np.zeros((8, 8), np.uint8))[:20]])
def test_bad_bytes_are_a_png_error(data):
    with pytest.raises(PngError) as info:
        decode_png(data)
    assert isinstance(info.value, ZodSamError) and isinstance(info.value, ValueError)
