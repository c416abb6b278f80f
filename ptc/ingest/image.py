"""Single-channel PNG/TIFF/EXR frames (machine-vision cameras) via OpenImageIO.

Never used for raws or FITS: the OpenImageIO wheel has no LibRaw plugin and its FITS reader halves
uint16 data and flips rows. Samples keep their native type (uint8/uint16 stay integer, half/float
become float32, double float64). Black is 0 and white the type's maximum unless the file declares
fewer bits (``oiio:BitsPerSample``, e.g. a 12-bit TIFF): OpenImageIO expands such samples to the
full type range by bit replication, so they are shifted back to their true N-bit values and white
is ``2**N - 1``. Float data have no known clip level (white ``inf``, noted). A PNG's sBIT chunk is
ignored by OpenImageIO, so a 16-bit PNG holding 12-bit values keeps white 65535 (use ``--white``).
"""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np
import OpenImageIO as oiio

from ptc.core.errors import InputError
from ptc.core.frame import FrameInfo, mono_layout
from ptc.ingest.limits import DEFAULT_MAX_FRAME_PIXELS, check_frame_size
from ptc.ingest.metadata import one_line

#: OpenImageIO sample type → (type to read as, numpy dtype returned).
SAMPLE_TYPES = {
    oiio.UINT8: ("uint8", np.uint8),
    oiio.UINT16: ("uint16", np.uint16),
    oiio.UINT32: ("uint32", np.uint32),
    oiio.HALF: ("float", np.float32),
    oiio.FLOAT: ("float", np.float32),
    oiio.DOUBLE: ("double", np.float64),
}


@contextmanager
def opened(path: str, max_pixels: int = DEFAULT_MAX_FRAME_PIXELS):
    """Yield an open ImageInput; OpenImageIO failures become InputError, and so does a header that
    claims a frame above ``max_pixels`` or the memory at hand (:func:`check_frame_size`)."""
    image = oiio.ImageInput.open(str(path))
    if image is None:
        raise InputError(path, one_line(f"cannot read image ({oiio.geterror() or 'OpenImageIO failed'})"))
    try:
        spec = image.spec()
        check_frame_size(path, spec.width, spec.height, max(spec.format.size(), 1) * max(spec.nchannels, 1),
                         max_pixels)
        yield image
    finally:
        image.close()


def _sample_type(spec, path: str) -> tuple[str, type]:
    """The read type and numpy dtype for a one-channel spec; rejects colour and odd sample types."""
    if spec.nchannels != 1:
        raise InputError(path, f"image has {spec.nchannels} channels (colour or alpha); a frame must be a "
                               "single-channel raw sensor image")
    if spec.format.basetype not in SAMPLE_TYPES:
        raise InputError(path, f"unsupported sample type {spec.format}")
    return SAMPLE_TYPES[spec.format.basetype]


def sample_bits(spec, dtype) -> int | None:
    """Bits per integer sample: the file's declared bits if fewer than the type holds, else the type's.

    None for float data.
    """
    if not np.issubdtype(dtype, np.integer):
        return None
    type_bits = np.iinfo(dtype).bits
    declared = spec.get_int_attribute("oiio:BitsPerSample", 0)
    return declared if 0 < declared < type_bits else type_bits


def describe(image, path: str) -> FrameInfo:
    """Return the FrameInfo of an open one-channel image, from its header alone."""
    spec = image.spec()
    _, dtype = _sample_type(spec, path)
    bits = sample_bits(spec, dtype)
    if bits is None:
        white_dn, notes = float("inf"), ("float data: no known clip level (use --white)",)
    else:
        white_dn, notes = float(2 ** bits - 1), (f"white level from {bits} bits per sample",)
    channels, names = mono_layout()
    return FrameInfo(
        path=str(path), format="image", width=spec.width, height=spec.height,
        cfa_pattern="mono", cfa_channels=channels, channel_names=names,
        black_level_dn=((0.0,),), white_level_dn=white_dn, bits_per_sample=bits,
        notes=notes + ("black level 0 DN assumed (use --black or dark frames)",),
    )


def pixels(image, info: FrameInfo) -> np.ndarray:
    """Return the image's samples in their native type, N-bit samples shifted back to their true values."""
    spec = image.spec()
    read_as, dtype = _sample_type(spec, info.path)
    data = image.read_image(0, 0, 0, 1, read_as)
    if data is None:
        raise InputError(info.path, one_line(f"cannot decode image ({image.geterror() or 'OpenImageIO failed'})"))
    samples = np.ascontiguousarray(np.asarray(data).reshape(spec.height, spec.width), dtype=dtype)
    if info.bits_per_sample is not None and info.bits_per_sample < samples.dtype.itemsize * 8:
        samples >>= samples.dtype.itemsize * 8 - info.bits_per_sample
    return samples
