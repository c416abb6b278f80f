"""Reading a burst: the uncompressed-DNG strip path is bit-exact and falls back whenever it must."""


import numpy as np
import pytest
from shared import SHARED_DATA as SHARED

from ptc.accumulate.burst import MixedSettings, accumulate
from ptc.core.buffers import BufferPool
from ptc.core.errors import InputError
from ptc.ingest import read_frame
from ptc.ingest.burst import read_burst
from ptc.ingest.decoders import fast_reader
from ptc.ingest.dng_strips import read_visible, strip_layout
from ptc.simulate import load_profile, simulate_burst, write_dng
from ptc.simulate.profiles import resized


def _dngs(folder, n=3, profile="fullframe-high-iso", prefix="f", **changes):
    p = resized(load_profile(profile), 96, 64)
    if changes:
        p = type(p)(**{**p.__dict__, **changes})
    frames, _ = simulate_burst(p, "ramp", n_frames=n, seed=3)
    paths = []
    for i, frame in enumerate(frames):
        path = str(folder / f"{prefix}{i}.dng")
        write_dng(path, frame.pixels, frame.info)
        paths.append(path)
    return paths


def test_strip_path_is_bit_exact_against_libraw(tmp_path):
    paths = _dngs(tmp_path, n=4)
    fast = list(read_burst(paths))
    slow = [read_frame(p) for p in paths]
    compare = {"black": True, "white": True, "pattern": True}
    chosen = fast_reader(paths[0], slow[0].pixels, slow[0].info, "auto", compare, BufferPool(2))
    assert chosen is not None and chosen[1] == "strips"  # the fast path is really taken
    for a, b in zip(fast, slow):
        assert a.info.path == b.info.path
        np.testing.assert_array_equal(a.pixels, b.pixels)
        assert a.pixels.dtype == np.uint16 and a.pixels.flags.c_contiguous
        assert (a.info.iso, a.info.exposure_s, a.info.black_level_dn, a.info.white_level_dn) == \
               (b.info.iso, b.info.exposure_s, b.info.black_level_dn, b.info.white_level_dn)


def test_a_file_with_other_settings_falls_back_and_is_caught(tmp_path):
    paths = _dngs(tmp_path, n=2) + _dngs(tmp_path, n=1, prefix="iso", iso=12800)
    frames = list(read_burst(paths))
    assert frames[-1].info.iso == 12800  # read by LibRaw with its own metadata
    with pytest.raises(MixedSettings):
        accumulate(iter(frames))


@pytest.mark.shared_data
def test_packed_or_compressed_raws_are_not_strip_readable():
    assert strip_layout(str(SHARED / "single-raws" / "tinydng_colorchart.dng")) is None  # 14-bit packed
    assert strip_layout(str(SHARED / "single-raws" / "imagemeta_CRW.CRW")) is None
    assert strip_layout(str(SHARED / "exiftool-stubs" / "DNG.dng")) is None  # lossless JPEG


def test_truncated_later_file_is_reported_by_the_normal_reader(tmp_path):
    paths = _dngs(tmp_path, n=3)
    data = open(paths[2], "rb").read()
    open(paths[2], "wb").write(data[: len(data) // 2])
    layout = strip_layout(paths[2])
    if layout is not None:
        with pytest.raises(OSError):
            read_visible(paths[2], layout)
    with pytest.raises(InputError) as err:
        list(read_burst(paths))
    assert err.value.path == paths[2]


def test_buffer_pool_reuses_only_buffers_nobody_holds():
    def address(a):
        return a.__array_interface__["data"][0]

    pool = BufferPool(capacity=2)
    first = pool.take((4, 5), np.uint16)
    first_address, view = address(first), first[1:, ::2]
    del first
    second = pool.take((4, 5), np.uint16)
    assert not np.shares_memory(second, view)  # a view keeps its buffer out of reuse
    second_address = address(second)
    del second
    assert address(pool.take((4, 5), np.uint16)) == second_address  # free again: reused
    kept = pool.take((4, 5), np.uint16)
    assert address(kept) == second_address
    del view
    third = pool.take((4, 5), np.uint16)
    assert address(third) == first_address  # its last view gone: reused
    extra = pool.take((4, 5), np.uint16)  # both pooled buffers held (kept, third): a new, unpooled one
    assert address(extra) not in (first_address, second_address)
    assert len(pool._buffers) == 2
    del kept
    floats = pool.take((5,), np.float64)  # the same 40 bytes as a (4, 5) uint16 frame: reused
    assert address(floats) == second_address and floats.shape == (5,) and floats.dtype == np.float64


def test_strip_reads_into_reused_buffers_stay_bit_exact(tmp_path):
    """Frames read through the pool equal LibRaw's, also when earlier frames are still held."""
    from ptc.ingest.burst import read_burst

    paths = _dngs(tmp_path, 6)
    frames = list(read_burst(paths, threads=2))  # every frame held: no buffer may be reused
    for path, frame in zip(paths, frames):
        np.testing.assert_array_equal(frame.pixels, read_frame(path).pixels)
    streamed = [(frame.info.path, frame.pixels.copy()) for frame in read_burst(paths, threads=2)]
    for path, pixels in streamed:  # each frame dropped at once: buffers are reused
        np.testing.assert_array_equal(pixels, read_frame(path).pixels)
