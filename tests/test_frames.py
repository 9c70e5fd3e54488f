"""store/frames.py: the frames MCAP written, read back by index, by every mcap reader, damaged."""

from __future__ import annotations

import io
import json
import random
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from hypothesis import given
from hypothesis import strategies as st
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer
from mcap_protobuf.decoder import DecoderFactory as PbDecoderFactory

from drotrack_annotate.errors import InputError, SourceError, StoreError
from drotrack_annotate.store import mcapio
from drotrack_annotate.store.frames import (
    FORMAT_VERSION,
    FRAMES_KIND,
    GT_ANNOTATIONS_TOPIC,
    GT_BOX_TOPIC,
    IMAGE_TOPIC,
    FrameOutOfRange,
    FrameStore,
    frame_at_time,
    frame_time_ns,
    frame_times_ns,
    read_imported_gt,
    write_frames,
)
from drotrack_annotate.synth import index_frames, read_frame_index
from drotrack_annotate.types import Box
from drotrack_annotate.video import encode_jpeg

N, W, H = 40, 320, 240


@pytest.fixture(scope="module")
def jpegs() -> list[bytes]:
    """Frames that carry their own index, as JPEG bytes."""
    return [encode_jpeg(f, 85) for f in index_frames(N, W, H, seed=3)]


def gt_boxes(n: int = N) -> list[Box | None]:
    return [None if i % 7 == 3 else Box(10.5 + i, 20.25, 30 + i / 4, 40) for i in range(n)]


@pytest.fixture(scope="module")
def store_path(tmp_path_factory: pytest.TempPathFactory, jpegs: list[bytes]) -> Path:
    d = tmp_path_factory.mktemp("session")
    write_frames(d / "frames.mcap", iter(jpegs), fps=29.97, width=W, height=H, source="synthetic", name="idx",
                 gt=gt_boxes(), gt_source="gt.txt")
    return d


# -- time ------------------------------------------------------------------------------------
def test_frame_time_ns_exact() -> None:
    assert [frame_time_ns(i, 30) for i in range(4)] == [0, 33_333_333, 66_666_667, 100_000_000]
    assert frame_time_ns(30000, 30000 / 1001) == 1001 * 10**9  # NTSC: no drift after 1000 s
    assert frame_time_ns(2997, 29.97) == 100 * 10**9
    assert frame_time_ns(np.int64(5), 10.0) == 500_000_000
    for bad in (-1, 1.5, True):
        with pytest.raises(InputError):
            frame_time_ns(bad, 30)  # type: ignore[arg-type]
    for fps in (0, -1, float("nan"), float("inf")):
        with pytest.raises(InputError):
            frame_time_ns(1, fps)


@given(st.integers(0, 10**7), st.sampled_from([1.0, 10.0, 23.976, 24.0, 25.0, 29.97, 30.0, 59.94, 60.0, 240.0, 1000.0]))
def test_frame_time_monotonic_and_invertible(i: int, fps: float) -> None:
    t = frame_time_ns(i, fps)
    assert frame_time_ns(i + 1, fps) > t
    assert frame_at_time(t, fps) == i


@pytest.mark.parametrize("fps", [30.0, 29.97, 30000 / 1001, 7.3])
def test_frame_times_vector_matches_scalar(fps: float) -> None:
    assert frame_times_ns(500, fps).tolist() == [frame_time_ns(i, fps) for i in range(500)]


# -- reading back ------------------------------------------------------------------------------
def test_info_and_topics(store_path: Path) -> None:
    with FrameStore.open(store_path) as fs:
        assert len(fs) == N
        assert (fs.info.width, fs.info.height, fs.info.fps, fs.info.frame_count) == (W, H, 29.97, N)
        assert (fs.info.source, fs.info.name) == ("synthetic", "idx")
        assert fs.topics() == {IMAGE_TOPIC: N, GT_ANNOTATIONS_TOPIC: N, GT_BOX_TOPIC: N}
        assert fs.metadata["format_version"] == str(FORMAT_VERSION)
        assert fs.metadata["tool_version"]


def test_jpeg_bytes_are_stored_as_is(store_path: Path, jpegs: list[bytes]) -> None:
    with FrameStore.open(store_path / "frames.mcap") as fs:  # the file itself opens too
        for i in random.Random(1).sample(range(N), N):
            assert fs.jpeg(i) == jpegs[i]


def test_random_access_returns_the_right_frame(store_path: Path) -> None:
    with FrameStore.open(store_path) as fs:
        for i in random.Random(2).sample(range(N), N):
            full = fs.frame(i)
            assert full.shape == (H, W, 3) and full.dtype == np.uint8
            assert read_frame_index(full) == i
            half = fs.frame(i, half=True)
            assert half.shape == (H // 2, W // 2, 3)
            assert read_frame_index(half) == i


def test_out_of_range(store_path: Path) -> None:
    with FrameStore.open(store_path) as fs:
        for bad in (-1, N, 10**9):
            with pytest.raises(FrameOutOfRange, match="out of range"):
                fs.frame(bad)
        with pytest.raises(IndexError):
            fs.jpeg(N)
        with pytest.raises(InputError):
            fs.jpeg(1.0)  # type: ignore[arg-type]
    with pytest.raises(StoreError, match="closed"):
        fs.jpeg(0)


def test_iter_frames_in_order_and_stops_early(store_path: Path) -> None:
    with FrameStore.open(store_path) as fs:
        assert [(i, read_frame_index(f)) for i, f in fs.iter_frames(5, 12)] == [(i, i) for i in range(5, 12)]
        assert [i for i, _ in fs.iter_frames(half=True)] == list(range(N))
        assert list(fs.iter_frames(N)) == []
        it = fs.iter_frames(read_ahead_depth=2)
        assert next(it)[0] == 0
        it.close()  # the consumer stops early: the thread must stop and be joined
        assert not [t for t in threading.enumerate() if t.name == "frame-read-ahead"]


def test_read_ahead_thread_is_joined_after_break(store_path: Path) -> None:
    with FrameStore.open(store_path) as fs:
        gen = fs.iter_frames(read_ahead_depth=1)
        for i, _ in gen:
            if i == 2:
                break
        gen.close()
        assert all(t.name != "frame-read-ahead" for t in threading.enumerate())


def test_concurrent_reads(store_path: Path) -> None:
    errors: list[str] = []
    with FrameStore.open(store_path) as fs:
        def worker(seed: int) -> None:
            rng = random.Random(seed)
            for _ in range(40):
                i = rng.randrange(N)
                got = read_frame_index(fs.frame(i, half=bool(rng.getrandbits(1))))
                if got != i:
                    errors.append(f"asked {i} got {got}")
        threads = [threading.Thread(target=worker, args=(s,)) for s in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    assert errors == []


# -- ground truth -------------------------------------------------------------------------
def test_gt_round_trip(store_path: Path) -> None:
    assert read_imported_gt(store_path) == gt_boxes()


def test_gt_annotations_match_frames_for_foxglove(store_path: Path) -> None:
    """Foxglove pairs image and annotations by exact timestamp; rectangles are the boxes."""
    with open(store_path / "frames.mcap", "rb") as fh:
        reader = make_reader(fh, decoder_factories=[PbDecoderFactory(), mcapio.JsonDecoderFactory()])
        image_ts: dict[int, tuple[int, int]] = {}
        boxes = gt_boxes()
        n_ann = n_json = 0
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            ts = (decoded.timestamp.seconds, decoded.timestamp.nanos) if hasattr(decoded, "timestamp") else None
            if channel.topic == IMAGE_TOPIC:
                assert schema.name == "foxglove.CompressedImage" and decoded.format == "jpeg"
                image_ts[message.sequence] = ts
                assert message.log_time == frame_time_ns(message.sequence, 29.97)
            elif channel.topic == GT_ANNOTATIONS_TOPIC:
                assert schema.name == "foxglove.ImageAnnotations"
                n_ann += 1
                b = boxes[message.sequence]
                assert ts == image_ts[message.sequence]
                if b is None:
                    assert len(decoded.points) == 0
                else:
                    (pa,) = decoded.points
                    assert (pa.timestamp.seconds, pa.timestamp.nanos) == ts
                    pts = [(p.x, p.y) for p in pa.points]
                    assert pts == [(b.x, b.y), (b.x2, b.y), (b.x2, b.y2), (b.x, b.y2)]
            elif channel.topic == GT_BOX_TOPIC:
                assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
                assert json.loads(schema.data)["properties"]["frame"]["type"] == "integer"
                n_json += 1
                b = boxes[decoded["frame"]]
                assert decoded == ({"frame": decoded["frame"], "absent": True} if b is None else
                                   {"frame": decoded["frame"], "x": b.x, "y": b.y, "w": b.w, "h": b.h})
        assert (len(image_ts), n_ann, n_json) == (N, N, N)


def test_no_gt(tmp_path: Path, jpegs: list[bytes]) -> None:
    write_frames(tmp_path / "frames.mcap", jpegs[:3], fps=30, width=W, height=H)
    assert read_imported_gt(tmp_path) is None
    with FrameStore.open(tmp_path) as fs:
        assert fs.topics() == {IMAGE_TOPIC: 3}


def test_gt_length_must_match(tmp_path: Path, jpegs: list[bytes]) -> None:
    for boxes, match in ((gt_boxes(5), f"5 lines but the sequence has {N} frames"),
                         (gt_boxes(N + 2), f"{N + 2} lines but the sequence has {N} frames")):
        with pytest.raises(InputError, match=match):
            write_frames(tmp_path / "frames.mcap", jpegs, fps=30, width=W, height=H, gt=boxes, gt_source="g.txt")
        assert list(tmp_path.iterdir()) == []  # nothing half-written, no temporary left


# -- other readers ------------------------------------------------------------------------
class _Unseekable(io.RawIOBase):
    def __init__(self, data: bytes) -> None:
        self._b = io.BytesIO(data)

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return False

    def readinto(self, buf) -> int:  # type: ignore[no-untyped-def]
        chunk = self._b.read(len(buf))
        buf[: len(chunk)] = chunk
        return len(chunk)


def test_non_seeking_readers_read_every_frame(store_path: Path, jpegs: list[bytes]) -> None:
    data = (store_path / "frames.mcap").read_bytes()
    msgs = [r for r in StreamReader(_Unseekable(data)).records if isinstance(r, Message)]
    assert len(msgs) == 3 * N
    reader = make_reader(_Unseekable(data))
    assert isinstance(reader, NonSeekingReader)
    seen = []
    for _schema, _channel, message in reader.iter_messages(topics=[IMAGE_TOPIC]):
        img = CompressedImage.FromString(message.data)
        assert img.data == jpegs[message.sequence] and img.frame_id == "camera"
        seen.append(message.sequence)
    assert seen == list(range(N))


# -- files from other writers ---------------------------------------------------------------
def _write_by_hand(path: Path, jpegs: list[bytes], compression: CompressionType, index_types: IndexType,
                   fps: float = 25.0, version: int = FORMAT_VERSION, frame_count: int | None = None) -> None:
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=64 * 1024, compression=compression, index_types=index_types)
        w.start()
        c = mcapio.protobuf_channel(w, IMAGE_TOPIC, CompressedImage)
        ann = mcapio.protobuf_channel(w, "/other", ImageAnnotations)
        for i, jpg in enumerate(jpegs):
            t = frame_time_ns(i, fps)
            w.add_message(ann, t, ImageAnnotations().SerializeToString(), t, i)
            w.add_message(c, t, CompressedImage(format="jpeg", data=jpg).SerializeToString(), t, i)
        mcapio.add_kind_metadata(w, FRAMES_KIND, version, {"fps": fps, "width": W, "height": H,
                                                           "frame_count": frame_count or len(jpegs)})
        w.finish()


@pytest.mark.parametrize("compression", [CompressionType.LZ4, CompressionType.ZSTD, CompressionType.NONE])
@pytest.mark.parametrize("with_message_index", [True, False])
def test_reads_compressed_and_unindexed_files(tmp_path: Path, jpegs: list[bytes], compression: CompressionType,
                                              with_message_index: bool) -> None:
    idx = IndexType.ALL if with_message_index else IndexType.ALL & ~IndexType.MESSAGE
    _write_by_hand(tmp_path / "frames.mcap", jpegs, compression, idx)
    with FrameStore.open(tmp_path) as fs:
        assert len(fs) == N and fs.info.fps == 25.0
        for i in random.Random(4).sample(range(N), 12):
            assert fs.jpeg(i) == jpegs[i]
        assert [read_frame_index(f) for _, f in fs.iter_frames(30)] == list(range(30, N))


# -- damaged and foreign files -----------------------------------------------------------
def test_truncated_and_garbage_files(tmp_path: Path, store_path: Path) -> None:
    data = (store_path / "frames.mcap").read_bytes()
    for name, content in [("half", data[: len(data) // 2]), ("tail", data[:-10]), ("empty", b""),
                          ("garbage", b"not an mcap file at all" * 50)]:
        d = tmp_path / name
        d.mkdir()
        (d / "frames.mcap").write_bytes(content)
        with pytest.raises(StoreError, match=str(d / "frames.mcap")):
            FrameStore.open(d)


def test_newer_format_version_refused(tmp_path: Path, jpegs: list[bytes]) -> None:
    _write_by_hand(tmp_path / "frames.mcap", jpegs[:3], CompressionType.NONE, IndexType.ALL, version=FORMAT_VERSION + 1)
    with pytest.raises(StoreError, match="newer drotrack-annotate"):
        FrameStore.open(tmp_path)


def test_metadata_and_messages_must_agree(tmp_path: Path, jpegs: list[bytes]) -> None:
    _write_by_hand(tmp_path / "frames.mcap", jpegs[:3], CompressionType.NONE, IndexType.ALL, frame_count=4)
    with pytest.raises(StoreError, match="holds 3 frames"):
        FrameStore.open(tmp_path)


def test_not_a_session(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="no such session"):
        FrameStore.open(tmp_path / "nope")
    with pytest.raises(SourceError, match="not a session"):
        FrameStore.open(tmp_path)
    with open(tmp_path / "frames.mcap", "wb") as fh:  # an MCAP file of someone else's
        w = Writer(fh)
        w.start()
        w.finish()
    with pytest.raises(StoreError, match="no 'drotrack.frames' metadata"):
        FrameStore.open(tmp_path)


def test_write_failure_leaves_nothing(tmp_path: Path, jpegs: list[bytes]) -> None:
    def frames():
        yield from jpegs[:5]
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError, match="No space"):
        write_frames(tmp_path / "frames.mcap", frames(), fps=30, width=W, height=H)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(InputError, match="no frames"):
        write_frames(tmp_path / "frames.mcap", [], fps=30, width=W, height=H)
    cancel = threading.Event()
    cancel.set()
    with pytest.raises(InputError, match="cancelled"):
        write_frames(tmp_path / "frames.mcap", jpegs, fps=30, width=W, height=H, cancel=cancel)
    assert list(tmp_path.iterdir()) == []


def test_corrupt_frame_bytes_give_store_error(tmp_path: Path, jpegs: list[bytes]) -> None:
    write_frames(tmp_path / "frames.mcap", [jpegs[0], b"\xff\xd8 not really a jpeg"], fps=30, width=W, height=H)
    with FrameStore.open(tmp_path) as fs:
        assert read_frame_index(fs.frame(0)) == 0
        with pytest.raises(StoreError, match="frame 1 does not decode"):
            fs.frame(1)
        with pytest.raises(StoreError, match="frame 1 does not decode"):
            list(fs.iter_frames())  # raised in the consumer, not lost in the thread


def test_half_decode_matches_resize(store_path: Path) -> None:
    with FrameStore.open(store_path) as fs:
        full, half = fs.frame(7), fs.frame(7, half=True)
    ref = cv2.resize(full, (W // 2, H // 2), interpolation=cv2.INTER_AREA)
    assert np.abs(ref.astype(int) - half.astype(int)).mean() < 4


def test_one_frame_costs_two_small_reads(store_path: Path, jpegs: list[bytes], monkeypatch: pytest.MonkeyPatch) -> None:
    """O(1) file access per frame after open and each chunk's one-time CRC check."""
    import os

    from drotrack_annotate.store import frames as frames_mod

    with FrameStore.open(store_path) as fs:
        reads: list[int] = []
        real = os.pread

        def counting(fd: int, n: int, off: int) -> bytes:
            reads.append(n)
            return real(fd, n, off)

        for i in range(N):  # the first read of each chunk checks its CRC (reads it once)
            fs.jpeg(i)
        monkeypatch.setattr(frames_mod.os, "pread", counting)
        for i in (N - 1, 0, N // 2):
            reads.clear()
            data = fs.jpeg(i)
            assert len(reads) == 2 and sum(reads) < len(data) + 200


def test_bit_rot_inside_a_frame_fails_the_chunk_crc(tmp_path: Path, store_path: Path, jpegs: list[bytes]) -> None:
    """A damaged copy must not be decoded and tracked silently (libjpeg only warns)."""
    data = bytearray((store_path / "frames.mcap").read_bytes())
    at = bytes(data).find(jpegs[5][200:232])  # somewhere inside frame 5's JPEG bytes
    assert at > 0
    data[at] ^= 0xFF
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "frames.mcap").write_bytes(bytes(data))
    with FrameStore.open(bad) as fs:
        with pytest.raises(StoreError, match="fails its CRC check"):
            fs.jpeg(5)
        with pytest.raises(StoreError, match="fails its CRC check"):
            list(fs.iter_frames())
